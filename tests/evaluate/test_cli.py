import csv
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from PIL import Image

from evaluate.cli import main

ROOT = Path(__file__).resolve().parents[2]
ARGS = ["--policies", "greedy", "random", "--env", "EurobotMissionFast-v0", "--episodes", "2", "--seed", "7",
        "--workers", "1", "--no-progress", "--bootstrap", "500"]


def rows(out):
    with open(out / "episodes.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.slow
def test_two_policy_run_writes_every_artefact_and_resumes_after_a_kill(tmp_path):
    out = tmp_path / "report"
    proc = subprocess.Popen([sys.executable, "-m", "evaluate", *ARGS, "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 240
    while time.time() < deadline:
        if (out / "episodes.csv").exists() and len(rows(out)) >= 1:
            break
        time.sleep(0.2)
    proc.kill()
    proc.wait()
    kept = rows(out)
    assert 1 <= len(kept) < 4, "the run finished before it could be killed"
    assert main([*ARGS, "--out", str(out), "--resume", "--video", "1"]) == 0
    final = rows(out)
    keys = [(r["policy"], r["seed"]) for r in final]
    assert sorted(keys) == sorted({("greedy", "7"), ("greedy", "8"), ("random", "7"), ("random", "8")})
    assert final[: len(kept)] == kept  # finished episodes kept exactly once, untouched
    for name in ("report.md", "summary.json", "scores.png", "score_over_time.png", "heatmap.png"):
        assert (out / name).is_file(), name
    for png in out.glob("*.png"):
        with Image.open(png) as im:
            assert im.format == "PNG" and im.size[0] > 200
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["statistics"]) == {"greedy", "random"} and "versions" in summary
    report = (out / "report.md").read_text()
    assert "greedy" in report and "random" in report
    # the videos of the resumed part exist (episodes run before the kill were not re-recorded)
    assert any(out.glob("videos/*.gif")) or len(kept) == 2


def test_bad_inputs_are_clear_errors(tmp_path, capsys):
    with pytest.raises(SystemExit, match="unknown env"):
        main(["--env", "Nope-v0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit, match="ppo:missing.zip"):
        main(["--policies", "ppo:missing.zip", "--env", "EurobotMissionFast-v0", "--out", str(tmp_path)])
    with pytest.raises(SystemExit):
        main(["--episodes", "0", "--out", str(tmp_path)])
