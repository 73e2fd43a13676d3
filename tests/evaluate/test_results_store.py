"""evaluate.results: the append-only episode CSV survives kills and resumes without duplicates."""

import json
import math
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from evaluate.results import (
    DuplicateEpisodeError,
    ResultsFileError,
    ResultsStore,
    parse_bool,
    write_json_atomic,
)

FIELDS = ("policy", "seed", "score", "in_nest")
CONVERT = {"seed": int, "score": float, "in_nest": parse_bool}
ROOT = Path(__file__).resolve().parents[2]


def episode(policy, seed):
    return {"policy": policy, "seed": seed, "score": seed * 0.1 + len(policy), "in_nest": seed % 2 == 0}


def test_append_and_load_round_trip(tmp_path):
    path = tmp_path / "out" / "episodes.csv"
    store = ResultsStore(path, FIELDS, converters=CONVERT)
    store.append(episode("greedy", 1000))
    store.append(episode("ppo", 1000))
    rows = ResultsStore(path, FIELDS, converters=CONVERT).load()
    assert rows == [episode("greedy", 1000), episode("ppo", 1000)]
    assert rows[0]["score"] == 1000 * 0.1 + 6  # floats round-trip exactly
    lines = path.read_text().splitlines()
    assert lines[0] == "policy,seed,score,in_nest" and len(lines) == 3
    assert store.done_keys() == {("greedy", 1000), ("ppo", 1000)}
    assert store.contains(("ppo", 1000)) and not store.contains(("ppo", 1001))
    assert len(store) == 2


def test_without_converters_values_are_text(tmp_path):
    store = ResultsStore(tmp_path / "e.csv", FIELDS)
    store.append(episode("greedy", 7))
    assert store.load()[0]["seed"] == "7"
    assert store.done_keys() == {("greedy", "7")}
    assert store.contains(("greedy", 7))


def test_duplicate_episode_is_refused(tmp_path):
    store = ResultsStore(tmp_path / "e.csv", FIELDS)
    store.append(episode("greedy", 1))
    with pytest.raises(DuplicateEpisodeError, match="greedy"):
        store.append(episode("greedy", 1))
    with pytest.raises(DuplicateEpisodeError):
        ResultsStore(tmp_path / "e.csv", FIELDS).append(episode("greedy", 1))
    assert len(ResultsStore(tmp_path / "e.csv", FIELDS).load()) == 1


def test_rows_must_have_exactly_the_columns(tmp_path):
    store = ResultsStore(tmp_path / "e.csv", FIELDS)
    with pytest.raises(ValueError, match="missing columns \\['in_nest'\\]"):
        store.append({"policy": "a", "seed": 1, "score": 2})
    with pytest.raises(ValueError, match="unknown columns \\['extra'\\]"):
        store.append({**episode("a", 1), "extra": 3})
    with pytest.raises(ValueError, match="'policy'.*line break"):
        store.append({**episode("a", 1), "policy": "two\nlines"})
    assert not (tmp_path / "e.csv").exists() or store.load() == []


def test_commas_and_quotes_survive(tmp_path):
    store = ResultsStore(tmp_path / "e.csv", FIELDS)
    store.append({**episode("x", 1), "policy": 'ppo:models/a,b "v2".zip'})
    assert store.load()[0]["policy"] == 'ppo:models/a,b "v2".zip'


def test_truncated_last_line_is_dropped_and_next_append_starts_fresh(tmp_path):
    path = tmp_path / "e.csv"
    store = ResultsStore(path, FIELDS, converters=CONVERT)
    store.append(episode("greedy", 1))
    store.append(episode("greedy", 2))
    with open(path, "a") as f:  # a kill in the middle of writing episode 3
        f.write("greedy,3,12.")
    resumed = ResultsStore(path, FIELDS, converters=CONVERT)
    assert [r["seed"] for r in resumed.load()] == [1, 2]
    assert resumed.done_keys() == {("greedy", 1), ("greedy", 2)}
    resumed.append(episode("greedy", 3))
    assert path.read_text().splitlines() == [
        "policy,seed,score,in_nest",
        "greedy,1,6.1,False",
        "greedy,2,6.2,True",
        "greedy,3,6.3,False",
    ]


def test_partial_line_left_after_the_store_was_opened(tmp_path):
    path = tmp_path / "e.csv"
    store = ResultsStore(path, FIELDS, converters=CONVERT)
    store.append(episode("a", 1))
    with open(path, "a") as f:
        f.write("a,2,1")
    assert [r["seed"] for r in store.load()] == [1]
    store.append(episode("a", 3))
    assert [r["seed"] for r in ResultsStore(path, FIELDS, converters=CONVERT).load()] == [1, 3]


def test_truncated_header_is_rewritten(tmp_path):
    path = tmp_path / "e.csv"
    path.write_text("policy,se")
    store = ResultsStore(path, FIELDS)
    assert store.load() == []
    store.append(episode("a", 1))
    assert path.read_text().splitlines()[0] == "policy,seed,score,in_nest"
    assert len(path.read_text().splitlines()) == 2


def test_header_mismatch_names_the_file(tmp_path):
    path = tmp_path / "old.csv"
    ResultsStore(path, FIELDS).append(episode("a", 1))
    with pytest.raises(ResultsFileError, match=r"old\.csv.*header.*differs") as err:
        ResultsStore(path, ("policy", "seed", "score"))
    assert str(path) in str(err.value)


def test_corrupt_middle_row_is_reported_with_its_line(tmp_path):
    path = tmp_path / "e.csv"
    path.write_text("policy,seed,score,in_nest\na,1,2.0,True\nbroken\na,3,1.0,False\n")
    with pytest.raises(ResultsFileError, match="line 3"):
        ResultsStore(path, FIELDS)


def test_resume_keeps_every_finished_episode_exactly_once(tmp_path):
    path = tmp_path / "e.csv"
    plan = [(p, s) for s in range(100, 106) for p in ("greedy", "random")]

    def run(stop_after=None):
        store = ResultsStore(path, FIELDS, converters=CONVERT)
        done = store.done_keys()
        for count, (policy, seed) in enumerate(k for k in plan if k not in done):
            if stop_after is not None and count == stop_after:
                with open(path, "a") as f:  # killed while writing this one
                    f.write(f"{policy},{seed},")
                return
            store.append(episode(policy, seed))

    run(stop_after=5)
    assert len(ResultsStore(path, FIELDS).load()) == 5
    run(stop_after=3)
    run()
    rows = ResultsStore(path, FIELDS, converters=CONVERT).load()
    assert sorted((r["policy"], r["seed"]) for r in rows) == sorted(plan)
    assert rows == [episode(p, s) for p, s in plan]


_WRITER = """
import sys, time
from evaluate.results import ResultsStore
store = ResultsStore(sys.argv[1], ("policy", "seed", "score", "in_nest"), converters={"seed": int})
done = store.done_keys()
for seed in range(40):
    if ("greedy", seed) in done:
        continue
    time.sleep(0.02)  # an episode
    store.append({"policy": "greedy", "seed": seed, "score": seed, "in_nest": True})
"""


def test_a_killed_writer_process_resumes_without_duplicates(tmp_path):
    path = tmp_path / "e.csv"
    cmd = [sys.executable, "-c", _WRITER, str(path)]
    proc = subprocess.Popen(cmd, cwd=ROOT)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        if path.exists() and path.read_text().count("\n") >= 6:
            break
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    kept = ResultsStore(path, FIELDS, converters={"seed": int}).load()
    assert 5 <= len(kept) < 40
    subprocess.run(cmd, cwd=ROOT, check=True, timeout=30)
    seeds = [r["seed"] for r in ResultsStore(path, FIELDS, converters={"seed": int}).load()]
    assert seeds == list(range(40))


@dataclass(frozen=True)
class _Summary:
    mean: float
    low: float


def test_write_json_atomic(tmp_path):
    path = tmp_path / "sub" / "summary.json"
    obj = {"n": np.int64(3), "mean": np.float32(1.5), "scores": np.array([1.0, 2.0]),
           "nan": math.nan, "ci": _Summary(1.0, 0.5), "path": tmp_path, "seeds": (1, 2)}
    assert write_json_atomic(path, obj) == path
    data = json.loads(path.read_text())
    assert data == {"n": 3, "mean": 1.5, "scores": [1.0, 2.0], "nan": None,
                    "ci": {"mean": 1.0, "low": 0.5}, "path": str(tmp_path), "seeds": [1, 2]}
    write_json_atomic(path, {"v": 2})
    assert json.loads(path.read_text()) == {"v": 2}
    assert os.listdir(path.parent) == ["summary.json"]  # no temporary file left behind
    with pytest.raises(TypeError, match="object"):
        write_json_atomic(path, {"bad": object()})
    assert json.loads(path.read_text()) == {"v": 2}
    assert os.listdir(path.parent) == ["summary.json"]


def test_a_key_stored_twice_in_the_file_is_refused_naming_both_lines(tmp_path):
    path = tmp_path / "e.csv"
    path.write_text("policy,seed,score,in_nest\na,1,2.0,True\na,2,1.0,False\na,1,2.0,True\n")
    with pytest.raises(ResultsFileError, match=r"e\.csv, line 4: duplicate episode \(policy a, seed 1\), "
                                               r"already on line 2"):
        ResultsStore(path, FIELDS)


def test_load_numbered_gives_the_file_lines(tmp_path):
    path = tmp_path / "e.csv"
    store = ResultsStore(path, FIELDS, converters=CONVERT)
    store.append(episode("a", 1))
    store.append({**episode("b", 2), "policy": 'quoted, "name"'})
    assert [(n, r["seed"]) for n, r in store.load_numbered()] == [(2, 1), (3, 2)]
    with open(path, "a") as f:
        f.write("c,x,1.0,True\n")
    with pytest.raises(ResultsFileError, match=r"line 4: column 'seed': cannot read 'x'"):
        ResultsStore(path, FIELDS, converters=CONVERT).load()


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_written_files_have_the_normal_mode(tmp_path, umask):
    old = os.umask(umask)
    try:
        path = tmp_path / "summary.json"
        path.write_text("{}")
        os.chmod(path, 0o600)  # an older summary written with the temporary file's mode
        write_json_atomic(path, {"v": 1})
        store = ResultsStore(tmp_path / "e.csv", FIELDS)
        store.append(episode("a", 1))
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    assert (tmp_path / "e.csv").stat().st_mode & 0o777 == 0o666 & ~umask
