"""evaluate.benchmark on fake benchmark modules: one subprocess each, figures back, failures reported."""

import ast
import json
import textwrap
from pathlib import Path

import pytest

from benchmarks.support.report import Figure
from benchmarks.support.run_figures import figures_from_json, figures_to_json
from evaluate import benchmark
from evaluate.benchmark import (
    BenchmarkRun,
    discover_modules,
    format_markdown,
    format_text,
    replace_marked_section,
    run_benchmarks,
    select_modules,
    target_counts,
    update_readme,
)

ROOT = Path(__file__).resolve().parents[2]

FAST = """
import os
from benchmarks.support.report import Figure

def run():
    print("noise on stdout must not matter")
    return [Figure("update time", 0.8, "ms", 1.0, note=f"pid {os.getpid()}"),
            Figure("kidnap recoveries", 7.0, "trials", 9.0, higher_is_better=True),
            Figure("first call", 0.25, "s")]
"""
SECOND = """
import os
from benchmarks.support.report import Figure

def run():
    return [Figure("pid", float(os.getpid()), "")]
"""
BROKEN = """
def run():
    raise RuntimeError("the map is missing")
"""
NO_RUN = """
def main():
    print("only main")
"""


@pytest.fixture()
def fake_package(tmp_path):
    pkg = tmp_path / "fakebench"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for name, body in {"bench_fast": FAST, "bench_second": SECOND, "bench_broken": BROKEN,
                       "bench_norun": NO_RUN}.items():
        (pkg / f"{name}.py").write_text(textwrap.dedent(body))
    return tmp_path


def test_runs_each_module_in_its_own_process_and_collects_figures(fake_package):
    modules = ["fakebench.bench_fast", "fakebench.bench_second", "fakebench.bench_broken", "fakebench.bench_norun"]
    runs = run_benchmarks(modules, root=ROOT, timeout=60, extra_path=[fake_package])
    fast, second, broken, norun = runs
    assert fast.ok and [f.name for f in fast.figures] == ["update time", "kidnap recoveries", "first call"]
    assert fast.figures[0] == Figure("update time", 0.8, "ms", 1.0, note=fast.figures[0].note)
    assert second.ok and fast.figures[0].note != f"pid {int(second.figures[0].value)}"
    assert not broken.ok and "the map is missing" in broken.error
    assert not norun.ok and "no run()" in norun.error
    assert target_counts(runs) == (1, 4)  # update time met, kidnap not; two failed modules count as unmet

    text = format_text(runs)
    lines = text.splitlines()
    assert any("update time" in line and "0.8 ms" in line and "<= 1 ms" in line and "yes" in line for line in lines)
    assert any("kidnap recoveries" in line and ">= 9 trials" in line and "NO" in line for line in lines)
    assert any("bench_broken" in line and "FAILED" in line and "RuntimeError" in line for line in lines)
    assert "1 of 4 targets met" in text and "FAILED: fakebench.bench_broken, fakebench.bench_norun" in text

    md = format_markdown(runs)
    assert md.splitlines()[0] == "| benchmark | figure | value | target | met | note |"
    assert "| bench_fast | kidnap recoveries | 7 trials | >= 9 trials | NO |  |" in md


def test_timeout_is_reported(fake_package):
    (fake_package / "fakebench" / "bench_slow.py").write_text("import time\ndef run():\n    time.sleep(30)\n")
    run = benchmark.run_module("fakebench.bench_slow", ROOT, timeout=3, extra_path=[fake_package])
    assert not run.ok and "timed out" in run.error


def test_discovery_order_and_selection(tmp_path):
    (tmp_path / "benchmarks").mkdir()
    for name in ("bench_slam", "bench_zeta", "bench_planning", "bench_env", "support_thing"):
        (tmp_path / "benchmarks" / f"{name}.py").write_text("")
    modules = discover_modules(tmp_path)
    assert modules == ["benchmarks.bench_planning", "benchmarks.bench_slam", "benchmarks.bench_env",
                       "benchmarks.bench_zeta"]
    assert select_modules(modules, ["slam", "bench_env"]) == ["benchmarks.bench_slam", "benchmarks.bench_env"]
    assert select_modules(modules, ["benchmarks.bench_zeta"]) == ["benchmarks.bench_zeta"]
    with pytest.raises(ValueError, match="unknown benchmark 'nope'.*planning"):
        select_modules(modules, ["nope"])


def test_the_project_benchmarks_all_have_run():
    names = discover_modules(ROOT)
    assert {"benchmarks.bench_planning", "benchmarks.bench_localization", "benchmarks.bench_slam"} <= set(names)
    for module in names:
        tree = ast.parse((ROOT / (module.replace(".", "/") + ".py")).read_text())
        runs = [n for n in tree.body if isinstance(n, ast.FunctionDef) and n.name == "run"]
        assert len(runs) == 1, f"{module} has no top-level run()"
        args = runs[0].args
        assert len(args.defaults) == len(args.posonlyargs + args.args), f"{module}.run() needs arguments"
        assert ast.unparse(runs[0].returns) == "list[Figure]", module


def test_readme_section_is_replaced_between_markers(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("# Title\n\n## Performance\n<!-- benchmarks:start -->\nold table\n<!-- benchmarks:end -->\n\nrest\n")
    runs = [BenchmarkRun("benchmarks.bench_x", (Figure("a", 1.0, "ms", 2.0),), 0.1)]
    update_readme(readme, format_markdown(runs))
    text = readme.read_text()
    assert "old table" not in text and "| bench_x | a | 1 ms | <= 2 ms | yes |  |" in text
    assert text.startswith("# Title\n\n## Performance\n<!-- benchmarks:start -->\n| benchmark")
    assert text.endswith("targets met; 1 benchmark modules in 0 s\n<!-- benchmarks:end -->\n\nrest\n")
    update_readme(readme, format_markdown(runs))
    assert readme.read_text() == text  # idempotent
    assert [p.name for p in tmp_path.iterdir()] == ["README.md"]


def test_readme_without_markers_is_an_error_naming_the_file(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("no markers here\n")
    with pytest.raises(ValueError, match="README.md.*benchmarks:start"):
        update_readme(readme, "table")
    assert readme.read_text() == "no markers here\n"
    with pytest.raises(ValueError, match="before"):
        replace_marked_section("<!-- benchmarks:end --> <!-- benchmarks:start -->", "x")


def test_figures_json_round_trip():
    figs = [Figure("a", 1.5, "ms", 2.0, True, "n"), Figure("b", float("nan"), "s")]
    back = figures_from_json(json.loads(json.dumps(figures_to_json(figs))))
    assert back[0] == figs[0] and back[1].name == "b"
    with pytest.raises(ValueError, match="figure 0"):
        figures_from_json([{"name": "x"}])


def test_cli_only_and_markdown(fake_package, monkeypatch, tmp_path, capsys):
    monkeypatch.setattr(benchmark, "discover_modules", lambda root: ["fakebench.bench_fast", "fakebench.bench_second"])
    monkeypatch.setenv("PYTHONPATH", str(fake_package))
    md = tmp_path / "bench.md"
    assert benchmark.main(["--only", "fast", "--markdown", str(md)]) == 0
    out = capsys.readouterr().out
    assert "update time" in out and "pid" not in out.split("update time")[0]
    assert "| bench_fast | update time |" in md.read_text()
    with pytest.raises(SystemExit):
        benchmark.main(["--only", "fast", "--update-readme"])
