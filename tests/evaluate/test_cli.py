"""python -m evaluate: artefacts, the run manifest, strict resume, the output folder, input errors, progress."""

import contextlib
import csv
import hashlib
import io
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest
from PIL import Image

import evaluate.cli as cli
from eurobot_gym.provenance import code_fingerprint, versions
from evaluate.cli import build_parser, main
from evaluate.manifest import canonical_sha256

ROOT = Path(__file__).resolve().parents[2]
ARGS = ["--policies", "greedy", "random", "--env", "EurobotMissionFast-v0", "--episodes", "2", "--seed", "7",
        "--workers", "1", "--no-progress", "--bootstrap", "500"]
# the base run of this module: like ARGS, with the progress lines on (stderr is not a terminal)
BASE = [a for a in ARGS if a != "--no-progress"]
UMASK = 0o002  # not the usual 022, so a mode copied from a default cannot pass for the umask's


def rows(out):
    with open(out / "episodes.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def options(argv, change):
    """``argv`` with each option of ``change`` (an option and its values) in place of the same option's values."""
    out = list(argv)
    i = 0
    while i < len(change):
        end = i + 1
        while end < len(change) and not change[end].startswith("--"):
            end += 1
        if change[i] in out:
            j = k = out.index(change[i])
            k += 1
            while k < len(out) and not out[k].startswith("--"):
                k += 1
            del out[j:k]
        out += change[i:end]
        i = end
    return out


def snapshot(folder):
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


class Calls:
    """Counts the episodes run in this process (--workers 1 runs them inline) and checks the manifest is there."""

    def __init__(self, monkeypatch, out=None):
        self.seen = []
        real = cli.run_episode

        def counted(spec):
            if out is not None:
                assert (out / "manifest.json").is_file(), "an episode ran before the manifest was written"
            self.seen.append((spec.label, spec.seed))
            return real(spec)

        monkeypatch.setattr(cli, "run_episode", counted)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """One finished run (greedy and random, seeds 7 and 8) and what it printed on stderr."""
    out = tmp_path_factory.mktemp("base") / "report"
    mp = pytest.MonkeyPatch()
    calls = Calls(mp, out)
    stderr = io.StringIO()  # not a terminal: the progress comes as lines
    old_mask = os.umask(UMASK)
    try:
        with contextlib.redirect_stderr(stderr):
            code = main([*BASE, "--out", str(out)])
    finally:
        os.umask(old_mask)
        mp.undo()
    assert code == 0
    return {"out": out, "stderr": stderr.getvalue(), "calls": calls.seen}


@pytest.fixture
def copy(base, tmp_path):
    """A private copy of the base run's folder."""
    out = tmp_path / "report"
    shutil.copytree(base["out"], out)
    return out


def run_err(capsys, argv):
    """main(argv) -> (exit code, stderr lines)."""
    code = main(argv)
    return code, capsys.readouterr().err.strip().splitlines()


# --- a run ----------------------------------------------------------------------


def test_a_run_writes_the_manifest_first_and_every_artefact_with_normal_modes(base):
    out = base["out"]
    assert sorted(base["calls"]) == [("greedy", 7), ("greedy", 8), ("random", 7), ("random", 8)]
    names = {p.name for p in out.iterdir()}
    assert names == {"manifest.json", "episodes.csv", "episodes_detail.jsonl", "summary.json", "report.md",
                     "scores.png", "score_over_time.png", "heatmap.png"}
    for p in out.iterdir():
        assert p.stat().st_mode & 0o777 == 0o666 & ~UMASK, f"{p.name}: {oct(p.stat().st_mode & 0o777)}"
    m = json.loads((out / "manifest.json").read_text())
    assert m["format"] == 1 and m["env_id"] == "EurobotMissionFast-v0" and m["opponent"] == "greedy"
    assert m["env_config"]["overrides"] == {"opponent": "greedy"}
    assert m["env_config"]["overrides_sha256"] == canonical_sha256({"opponent": "greedy"})
    assert len(m["env_config"]["resolved_sha256"]) == 64
    assert [(p["spec"], p["label"], p["model_files"]) for p in m["policies"]] == [("greedy", "greedy", []),
                                                                                  ("random", "random", [])]
    assert m["seeds"] == {"first": 7, "episodes": 2, "last": 8}
    assert m["versions"] == versions() and m["code_fingerprint"] == code_fingerprint()
    assert m["created"].endswith("Z")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [7, 8] and summary["episodes"] == 4 and summary["missing"] == []
    assert summary["manifest"] == m and summary["versions"] == versions()
    assert {k: v["score"]["n"] for k, v in summary["statistics"].items()} == {"greedy": 2, "random": 2}
    assert "manifest.json" in (out / "report.md").read_text()


def test_progress_is_a_line_per_episode_when_stderr_is_not_a_terminal(base):
    lines = [ln for ln in base["stderr"].splitlines() if ln.startswith("evaluate: ") and "episodes," in ln]
    assert [ln.split()[1] for ln in lines] == ["1/4", "2/4", "3/4", "4/4"]
    assert "s left" in lines[0] and "left" not in lines[-1]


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
    # a process of its own, like the killed run: both fingerprint the sources as they are on disk now
    # (this test process did so at its start; in a checkout being edited, that could refuse the resume)
    subprocess.run([sys.executable, "-m", "evaluate", *ARGS, "--out", str(out), "--resume", "--video", "1"],
                   cwd=ROOT, check=True, stdout=subprocess.DEVNULL, timeout=240)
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


# --- resume -----------------------------------------------------------------------


@pytest.mark.parametrize("change,field,was,asked", [
    (["--env", "EurobotMission-v0"], "env_id", "EurobotMissionFast-v0", "EurobotMission-v0"),
    (["--opponent", "none"], "opponent", "greedy", "none"),
    (["--config", "CONFIG"], "env_config.overrides", '{"opponent":"greedy"}', '"max_steps":300'),
    (["--policies", "greedy", "heuristic"], "policies", "greedy random", "greedy heuristic"),
    (["--policies", "random", "greedy"], "policies", "greedy random", "random greedy"),
    (["--episodes", "1"], "seeds.episodes", "episodes 2", "asks for 1"),
    (["--seed", "8"], "seeds.first", "first seed 7", "asks for 8"),
])
def test_resume_refuses_another_experiment_naming_the_field(copy, tmp_path, capsys, change, field, was, asked):
    config = tmp_path / "cfg.yaml"
    config.write_text("max_steps: 300\n")
    change = [str(config) if a == "CONFIG" else a for a in change]
    before = snapshot(copy)
    argv = options(ARGS, change) + ["--out", str(copy), "--resume"]
    code, err = run_err(capsys, argv)
    assert code == 2
    assert len(err) == 1 and err[0].startswith(f"error: --resume: {copy} was run with "), err
    assert f"(field {field})" in err[0] and was in err[0] and asked in err[0], err[0]
    assert "use another --out or --overwrite" in err[0]
    assert snapshot(copy) == before  # nothing run, nothing rewritten


def test_resume_refuses_other_versions_or_code(copy, capsys):
    m = json.loads((copy / "manifest.json").read_text())
    m["versions"]["numpy"] = "0.0.1"
    (copy / "manifest.json").write_text(json.dumps(m))
    code, err = run_err(capsys, ARGS + ["--out", str(copy), "--resume"])
    assert code == 2 and "(field versions.numpy)" in err[0] and "0.0.1" in err[0], err
    m["versions"] = versions()
    m["code_fingerprint"] = "0" * 64
    (copy / "manifest.json").write_text(json.dumps(m))
    code, err = run_err(capsys, ARGS + ["--out", str(copy), "--resume"])
    assert code == 2 and "(field code_fingerprint)" in err[0] and "000000000000" in err[0], err


def test_resume_refuses_a_changed_model_file(tmp_path, monkeypatch, capsys):
    import policies

    real_make = policies.make
    # a "model" played by the greedy task manager: the manifest hashes the file, no torch needed
    def make(spec, env=None, seed=0):
        return real_make("greedy" if spec.startswith("ppo:") else spec, env, seed)

    monkeypatch.setattr(policies, "make", make)
    model = tmp_path / "agent.zip"
    model.write_bytes(b"weights v1")
    out = tmp_path / "report"
    argv = ["--policies", "greedy", f"ppo:{model}", "--env", "EurobotMissionFast-v0", "--episodes", "1",
            "--seed", "3", "--workers", "1", "--no-progress", "--bootstrap", "200", "--out", str(out)]
    assert main(argv) == 0
    m = json.loads((out / "manifest.json").read_text())
    assert m["policies"][1]["label"] == "ppo:agent"
    assert m["policies"][1]["model_files"] == [{"path": str(model.resolve()),
                                                "sha256": hashlib.sha256(b"weights v1").hexdigest()}]
    assert {r["policy"] for r in rows(out)} == {"greedy", "ppo:agent"}
    assert main(argv + ["--resume"]) == 0  # the same file: accepted
    assert "--resume: 2 of 2 episodes already in" in capsys.readouterr().err
    model.write_bytes(b"weights v2")
    code, err = run_err(capsys, argv + ["--resume"])
    assert code == 2 and "(field policies[ppo:agent].model_files)" in err[0], err
    assert hashlib.sha256(b"weights v1").hexdigest()[:12] in err[0]
    assert hashlib.sha256(b"weights v2").hexdigest()[:12] in err[0]


def test_resume_with_more_episodes_runs_only_the_new_seeds(copy, monkeypatch):
    before = rows(copy)
    created = json.loads((copy / "manifest.json").read_text())["created"]
    calls = Calls(monkeypatch, copy)
    argv = options(ARGS, ["--episodes", "3"])
    assert main(argv + ["--out", str(copy), "--resume"]) == 0
    assert sorted(calls.seen) == [("greedy", 9), ("random", 9)]
    after = rows(copy)
    assert after[:4] == before and len(after) == 6
    m = json.loads((copy / "manifest.json").read_text())
    assert m["seeds"] == {"first": 7, "episodes": 3, "last": 9} and m["created"] == created and "updated" in m
    summary = json.loads((copy / "summary.json").read_text())
    assert summary["seeds"] == [7, 9] and summary["episodes"] == 6
    # the same command again: nothing left to run
    calls.seen.clear()
    assert main(argv + ["--out", str(copy), "--resume"]) == 0
    assert calls.seen == []


def test_a_failed_episode_is_reported_missing_and_resume_runs_it(tmp_path, monkeypatch, caplog):
    out = tmp_path / "report"
    real = cli.run_episode

    def failing(spec):
        if (spec.label, spec.seed) == ("random", 8):
            raise RuntimeError("boom")
        return real(spec)

    monkeypatch.setattr(cli, "run_episode", failing)
    assert main(ARGS + ["--out", str(out)]) == 1
    assert "episode random seed 8 failed: RuntimeError: boom" in caplog.text
    summary = json.loads((out / "summary.json").read_text())
    assert summary["missing"] == [{"policy": "random", "seed": 8}] and summary["episodes"] == 3
    assert [(f["policy"], f["seed"]) for f in summary["failures"]] == [("random", 8)]
    assert {k: v["score"]["n"] for k, v in summary["statistics"].items()} == {"greedy": 2, "random": 1}
    monkeypatch.setattr(cli, "run_episode", real)  # the fault is gone
    calls = Calls(monkeypatch, out)
    assert main(ARGS + ["--out", str(out), "--resume"]) == 0
    assert calls.seen == [("random", 8)]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["missing"] == [] and summary["failures"] == [] and summary["episodes"] == 4


def test_a_duplicated_row_is_an_error_naming_the_line(copy, capsys, monkeypatch):
    lines = (copy / "episodes.csv").read_text().splitlines(keepends=True)
    with open(copy / "episodes.csv", "a") as fh:
        fh.write(lines[1])  # greedy, seed 7 again, as line 6
    before = snapshot(copy)
    calls = Calls(monkeypatch)
    code, err = run_err(capsys, ARGS + ["--out", str(copy), "--resume"])
    assert code == 2 and calls.seen == []
    assert err == [f"error: {copy / 'episodes.csv'}, line 6: duplicate episode (policy greedy, seed 7), "
                   "already on line 2"]
    assert snapshot(copy) == before


@pytest.mark.parametrize("edit,reason", [
    (lambda r: {**r, "seed": "500", "score": "999"}, "seed 500 is not one of this run's seeds 7..8"),
    (lambda r: {**r, "policy": "heuristic"}, "policy heuristic is not one of this run's policies (greedy, random)"),
    (lambda r: {**r, "seed": "9"}, "seed 9 is not one of this run's seeds 7..8"),
    (lambda r: {**r, "seed": "9", "env_id": "EurobotMission-v0"}, "seed 9"),
])
def test_a_foreign_row_is_an_error_naming_the_line(copy, capsys, edit, reason):
    first = rows(copy)[0]
    with open(copy / "episodes.csv", "a", newline="") as fh:
        csv.writer(fh, lineterminator="\n").writerow(edit(first).values())
    before = snapshot(copy)
    code, err = run_err(capsys, ARGS + ["--out", str(copy), "--resume"])
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith(f"error: {copy / 'episodes.csv'}, line 6: foreign row: {reason}"), err[0]
    assert snapshot(copy) == before


def test_a_row_of_another_env_is_foreign(copy, capsys):
    lines = (copy / "episodes.csv").read_text().splitlines(keepends=True)
    (copy / "episodes.csv").write_text(lines[0] + lines[1].replace("EurobotMissionFast-v0", "EurobotMission-v0")
                                       + "".join(lines[2:]))
    code, err = run_err(capsys, ARGS + ["--out", str(copy), "--resume"])
    assert code == 2
    assert "line 2: foreign row: env EurobotMission-v0 is not this run's env EurobotMissionFast-v0" in err[0], err


def test_resume_needs_a_readable_manifest(copy, capsys):
    (copy / "manifest.json").write_text("{not json")
    code, err = run_err(capsys, ARGS + ["--out", str(copy), "--resume"])
    assert code == 2 and len(err) == 1 and "manifest.json is not valid JSON" in err[0], err
    (copy / "manifest.json").unlink()
    before = snapshot(copy)
    code, err = run_err(capsys, ARGS + ["--out", str(copy), "--resume"])
    assert code == 2 and len(err) == 1 and f"{copy} has no manifest.json" in err[0], err
    assert snapshot(copy) == before


def test_resume_into_a_missing_folder_starts_a_run(tmp_path, capsys):
    out = tmp_path / "new"
    argv = ["--policies", "greedy", "--env", "EurobotMissionFast-v0", "--episodes", "1", "--seed", "4",
            "--workers", "1", "--no-progress", "--bootstrap", "200", "--out", str(out), "--resume"]
    assert main(argv) == 0
    assert json.loads((out / "manifest.json").read_text())["seeds"] == {"first": 4, "episodes": 1, "last": 4}
    assert [(r["policy"], r["seed"]) for r in rows(out)] == [("greedy", "4")]


# --- the output folder ------------------------------------------------------------


def test_an_existing_out_is_refused_without_resume_or_overwrite_and_nothing_is_deleted(copy, capsys, monkeypatch):
    before = snapshot(copy)
    calls = Calls(monkeypatch)
    code, err = run_err(capsys, ARGS + ["--out", str(copy)])
    assert code == 2 and calls.seen == [] and len(err) == 1, err
    assert err[0].startswith(f"error: --out {copy} already holds ") and "--resume" in err[0] and "--overwrite" in err[0]
    assert snapshot(copy) == before
    other = copy.parent / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    code, err = run_err(capsys, ARGS + ["--out", str(other)])
    assert code == 2 and "notes.txt" in err[0]
    assert snapshot(other) == {"notes.txt": b"keep me"}


def test_overwrite_removes_only_evaluates_files(copy, capsys, caplog):
    (copy / "notes.txt").write_text("keep me")
    (copy / "videos").mkdir()
    (copy / "videos" / "greedy_seed7.gif").write_bytes(b"GIF89a")
    (copy / "videos" / "keep.txt").write_text("mine")
    argv = options(ARGS, ["--episodes", "1"])
    assert main(argv + ["--out", str(copy), "--overwrite"]) == 0
    err = capsys.readouterr().err
    for name in ("manifest.json", "episodes.csv", "summary.json", "heatmap.png", "videos/greedy_seed7.gif"):
        assert f"--overwrite: removed {copy / name}" in err, name
    assert (copy / "notes.txt").read_text() == "keep me" and (copy / "videos" / "keep.txt").read_text() == "mine"
    assert not (copy / "videos" / "greedy_seed7.gif").exists()
    assert "left alone: notes.txt, videos/" in caplog.text
    assert sorted((r["policy"], r["seed"]) for r in rows(copy)) == [("greedy", "7"), ("random", "7")]
    assert json.loads((copy / "manifest.json").read_text())["seeds"]["episodes"] == 1


def test_resume_and_overwrite_together_are_refused(tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(ARGS + ["--out", str(tmp_path), "--resume", "--overwrite"])
    assert exc.value.code == 2


# --- the command line ---------------------------------------------------------------


def test_help_shows_every_default():
    parser = build_parser()
    formatter = parser._get_formatter()
    for action in parser._actions:
        if action.option_strings and action.dest != "help":
            assert "(default: " in formatter._get_help_string(action), action.dest
    text = " ".join(parser.format_help().split())
    for expected in ("(default: reports/evaluate)", "(default: EurobotMission-v0)", "(default: 20)",
                     "(default: greedy heuristic)", "(default: 1000)", "(default: off)",
                     "greedy, heuristic, planner, random, ppo:PATH", "ppo:ppo_fast", "rllib:PATH", "planner:KEY=VALUE,...",
                     "EurobotMission-v0, EurobotMissionFast-v0, EurobotMissionSLAM-v0"):
        assert expected in text, expected


def _yaml(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize("argv,expected", [
    (["--env", "CartPole-v1"], "--env 'CartPole-v1' is not a Eurobot env; use one of: EurobotMission-v0, "
                               "EurobotMissionFast-v0, EurobotMissionSLAM-v0"),
    (["--config", "MISSING"], "--config: cannot read config file"),
    (["--config", "BADYAML"], "is not valid YAML"),
    (["--config", "LIST"], "must hold a mapping at the top level"),
    (["--config", "BADKEY"], "foo: unknown key (known keys: "),
    (["--config", "BADVALUE"], "max_steps"),
    (["--policies", "ppo:missing.zip"], "--policies ppo:missing.zip: "),
    (["--policies", "greedy", "nope"], "--policies nope: unknown policy 'nope'"),
])
def test_bad_inputs_are_one_line_errors_with_exit_code_2(tmp_path, capsys, argv, expected):
    files = {"MISSING": str(tmp_path / "absent.yaml"), "BADYAML": _yaml(tmp_path, "b.yaml", "a: [1\n"),
             "LIST": _yaml(tmp_path, "l.yaml", "- 1\n"), "BADKEY": _yaml(tmp_path, "k.yaml", "foo: 1\n"),
             "BADVALUE": _yaml(tmp_path, "v.yaml", "max_steps: 0\n")}
    argv = [files.get(a, a) for a in argv]
    out = tmp_path / "out"
    code, err = run_err(capsys, ["--env", "EurobotMissionFast-v0", "--episodes", "1", *argv, "--out", str(out)])
    assert code == 2
    assert len(err) == 1 and err[0].startswith("error: ") and expected in err[0], err
    assert not out.exists()


def test_an_input_error_from_the_command_has_no_traceback(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "evaluate", "--env", "CartPole-v1", "--out", str(tmp_path / "o")],
                          cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "error: --env 'CartPole-v1' is not a Eurobot env; use one of: EurobotMission-v0, EurobotMissionFast-v0, "
        "EurobotMissionSLAM-v0"]


def test_argument_errors_exit_with_code_2(tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["--episodes", "0", "--out", str(tmp_path)])
    assert exc.value.code == 2


def test_a_policy_opponent_plays_and_is_recorded(tmp_path):
    out = tmp_path / "opp"
    argv = ["--policies", "greedy", "--env", "EurobotMissionFast-v0", "--episodes", "1", "--seed", "7",
            "--workers", "1", "--no-progress", "--bootstrap", "50", "--opponent", "heuristic", "--out", str(out)]
    with contextlib.redirect_stdout(io.StringIO()):
        assert main(argv) == 0
    (row,) = rows(out)
    assert int(row["opponent_score"]) > 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["opponent"] == "heuristic" and manifest["opponent_model_files"] == []
    assert manifest["env_config"]["overrides"]["opponent"] == "heuristic"
    summary = json.loads((out / "summary.json").read_text())
    assert summary["opponent"] == "heuristic"
    # another opponent on --resume is refused
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        assert main(options(argv, ["--opponent", "random", "--resume"])) == 2
    assert "opponent" in err.getvalue()


def test_a_bad_opponent_is_an_input_error(tmp_path):
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        assert main(["--env", "EurobotMissionFast-v0", "--opponent", "bogus", "--out", str(tmp_path / "o")]) == 2
    assert "--opponent bogus" in err.getvalue() and "scripted opponent" in err.getvalue()
