"""evaluate.report: the Markdown report and the terminal table carry the numbers they were given."""

import pytest

from evaluate.report import POLICY_COLUMNS, format_terminal_report, markdown_table, text_table, write_report
from evaluate.stats import PairedComparison, SampleSummary, WinRate


def rows():
    greedy = {
        "policy": "greedy", "episodes": 20,
        "score": SampleSummary(n=20, mean=61.25, ci_low=55.5, ci_high=66.75, median=62.0, std=9.0, confidence=0.95),
        "win_rate": WinRate(wins=14, draws=2, n=20, rate=0.75, low=0.53, high=0.89, confidence=0.95),
        "crates_delivered": 5.35, "pantries_majority": 2.4, "nest_share": 0.9,
        "invalid_options": 0.0, "failed_options": 1.25, "collisions": 0.5,
        "localization_error": 0.0123, "decisions": 17.5,
    }
    ppo = {"policy": "ppo", "episodes": 20, "score": 70.0, "win_rate": 0.8}
    return [greedy, ppo]


COMPARISONS = {"ppo": PairedComparison(n=20, mean_difference=8.75, ci_low=2.5, ci_high=15.0, confidence=0.95,
                                       n_positive=14, n_negative=4, n_zero=2, sign_test_p=0.0309,
                                       wilcoxon_p=0.0004)}


def test_markdown_report_contains_the_numbers(tmp_path):
    plot = tmp_path / "plots" / "scores.png"
    plot.parent.mkdir()
    plot.write_bytes(b"png")
    out = write_report(tmp_path / "report.md", rows(), COMPARISONS, [plot], notes=["seeds 1000-1019"])
    text = out.read_text()
    for expected in ("61.2 [55.5, 66.8]", "62.0", "75% [53, 89]", "5.3", "2.4", "90%", "0.00", "1.25",
                     "0.50", "1.2", "17.5", "| ppo |", "70.0", "80%", "seeds 1000-1019",
                     "+8.8 [+2.5, +15.0]", "14 / 4 / 2", "0.031", "< 0.001", "against greedy",
                     "![scores](plots/scores.png)"):
        assert expected in text, expected
    table = [line for line in text.splitlines() if line.startswith("| greedy")]
    assert len(table) == 1 and table[0].count("|") == len(POLICY_COLUMNS) + 1
    ppo_row = next(line for line in text.splitlines() if line.startswith("| ppo |"))
    assert ppo_row.count(" - ") >= 8  # missing values are shown as "-"


def test_terminal_report_aligns_columns():
    text = format_terminal_report(rows(), COMPARISONS)
    lines = text.splitlines()
    assert lines[0].startswith("policy") and "mean score [95% CI]" in lines[0]
    assert lines[2].startswith("greedy") and "61.2 [55.5, 66.8]" in lines[2]
    assert "Paired comparisons against greedy" in text and "+8.8 [+2.5, +15.0]" in text
    widths = {len(line) for line in lines[:4]}
    assert len(widths) == 1  # header, rule and the rows line up


def test_table_helpers():
    assert markdown_table(["a", "b"], [["x|y", "1"]], align="lr") == "| a | b |\n| :--- | ---: |\n| x\\|y | 1 |"
    assert text_table(["name", "v"], [["a", "10"], ["bbb", "2"]]).splitlines() == ["name   v", "----  --",
                                                                                   "a     10", "bbb    2"]
    with pytest.raises(ValueError, match="align"):
        text_table(["a"], [], align="x")


def test_rows_need_a_policy_name(tmp_path):
    with pytest.raises(ValueError, match="policy"):
        write_report(tmp_path / "r.md", [{"episodes": 3}])
