"""evaluate.manifest: what a run is recorded with, and which changes --resume accepts."""

import copy
import hashlib
import json

import pytest

from evaluate.manifest import (
    FORMAT_VERSION,
    ManifestError,
    build_manifest,
    canonical_sha256,
    check_resume,
    read_manifest,
    seed_range,
    write_manifest,
)


@pytest.fixture
def model(tmp_path):
    path = tmp_path / "models" / "agent.zip"
    path.parent.mkdir()
    path.write_bytes(b"weights v1")
    return path


def manifest(model, **changes):
    kw = dict(env_id="EurobotMissionFast-v0", opponent="greedy", overrides={"opponent": "greedy", "max_steps": 300},
              resolved={"max_steps": 300, "opponent": "greedy", "world": {"a": 1.5}},
              policy_specs=["greedy", f"ppo:{model}"], first_seed=100, episodes=4)
    kw.update(changes)
    return build_manifest(**kw)


def test_the_manifest_holds_what_an_episode_depends_on(model):
    m = manifest(model, config_file="cfg.yaml")
    assert m["format"] == FORMAT_VERSION and m["tool"] == "evaluate"
    assert m["env_id"] == "EurobotMissionFast-v0" and m["opponent"] == "greedy" and m["config_file"] == "cfg.yaml"
    assert m["env_config"]["overrides"] == {"opponent": "greedy", "max_steps": 300}
    canonical = '{"max_steps":300,"opponent":"greedy"}'
    assert m["env_config"]["overrides_sha256"] == hashlib.sha256(canonical.encode()).hexdigest()
    assert m["env_config"]["resolved_sha256"] == canonical_sha256({"world": {"a": 1.5}, "opponent": "greedy",
                                                                   "max_steps": 300})
    assert m["policies"] == [
        {"spec": "greedy", "label": "greedy", "model_files": []},
        {"spec": f"ppo:{model}", "label": "ppo:agent",
         "model_files": [{"path": str(model.resolve()), "sha256": hashlib.sha256(b"weights v1").hexdigest()}]},
    ]
    assert m["seeds"] == {"first": 100, "episodes": 4, "last": 103} and seed_range(m) == range(100, 104)
    assert {"python", "numpy", "torch", "gymnasium"} <= set(m["versions"])
    assert len(m["code_fingerprint"]) == 64


def test_key_order_does_not_change_the_config_hash():
    assert canonical_sha256({"a": 1, "b": {"c": 2, "d": 3}}) == canonical_sha256({"b": {"d": 3, "c": 2}, "a": 1})
    assert canonical_sha256({"a": 1}) != canonical_sha256({"a": 1.5})


def test_an_unchanged_run_resumes_as_it_was(model):
    old = manifest(model)
    new = manifest(model, policy_specs=["greedy", f"ppo:{model.resolve()}"])  # the same file spelled otherwise
    new["created"] = "later"
    assert check_resume(old, new, "out") == old


def test_more_episodes_grow_the_manifest(model):
    old = manifest(model)
    new = manifest(model, episodes=10)
    kept = check_resume(old, new, "out")
    assert kept["seeds"] == {"first": 100, "episodes": 10, "last": 109}
    assert kept["created"] == old["created"] and kept["updated"] == new["created"]
    assert old["seeds"]["episodes"] == 4  # the old one untouched


@pytest.mark.parametrize("change,field,was,asked", [
    ({"env_id": "EurobotMission-v0"}, "env_id", "with env EurobotMissionFast-v0", "asks for EurobotMission-v0"),
    ({"opponent": "none"}, "opponent", "opponent greedy", "none"),
    ({"overrides": {"opponent": "greedy", "max_steps": 200}}, "env_config.overrides", '"max_steps":300',
     '"max_steps":200'),
    ({"resolved": {"max_steps": 300, "opponent": "greedy", "world": {"a": 2.0}}}, "env_config.resolved_sha256",
     "resolved env config", "sha256"),
    ({"policy_specs": ["greedy"]}, "policies", "policies greedy ppo:agent", "asks for greedy ("),
    ({"first_seed": 101}, "seeds.first", "first seed 100", "asks for 101"),
    ({"episodes": 3}, "seeds.episodes", "episodes 4", "asks for 3"),
])
def test_a_change_that_changes_episodes_is_refused_naming_the_field(model, change, field, was, asked):
    old = manifest(model)
    with pytest.raises(ManifestError) as err:
        check_resume(old, manifest(model, **change), "reports/x")
    text = str(err.value)
    assert text.startswith("--resume: reports/x was run with ") and "\n" not in text
    assert f"(field {field})" in text and was in text and asked in text, text
    assert text.endswith("use another --out or --overwrite")


def test_another_model_file_is_refused(model, tmp_path):
    old = manifest(model)
    model.write_bytes(b"weights v2")
    with pytest.raises(ManifestError, match=r"field policies\[ppo:agent\]\.model_files") as err:
        check_resume(old, manifest(model), "out")
    assert hashlib.sha256(b"weights v1").hexdigest()[:12] in str(err.value)
    assert hashlib.sha256(b"weights v2").hexdigest()[:12] in str(err.value)


def test_other_versions_or_code_are_refused(model):
    old = manifest(model)
    new = copy.deepcopy(old)
    new["versions"]["torch"] = "9.9.9"
    with pytest.raises(ManifestError, match=r"torch .* 9\.9\.9 \(field versions\.torch\)"):
        check_resume(old, new, "out")
    new = copy.deepcopy(old)
    new["versions"]["newlib"] = "1.0"
    with pytest.raises(ManifestError, match=r"newlib absent, this run asks for 1\.0"):
        check_resume(old, new, "out")
    new = copy.deepcopy(old)
    new["code_fingerprint"] = "f" * 64
    with pytest.raises(ManifestError, match=r"field code_fingerprint"):
        check_resume(old, new, "out")


def test_read_manifest_round_trip_and_errors(model, tmp_path):
    m = manifest(model)
    path = write_manifest(tmp_path, m)
    assert path == tmp_path / "manifest.json" and read_manifest(path) == json.loads(json.dumps(m))
    with pytest.raises(ManifestError, match="does not exist"):
        read_manifest(tmp_path / "absent.json")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(ManifestError, match="not valid JSON"):
        read_manifest(bad)
    bad.write_text("[1]")
    with pytest.raises(ManifestError, match="JSON object"):
        read_manifest(bad)
    bad.write_text(json.dumps({**m, "format": FORMAT_VERSION + 1}))
    with pytest.raises(ManifestError, match=f"format {FORMAT_VERSION + 1}"):
        read_manifest(bad)
    partial = copy.deepcopy(m)
    del partial["seeds"]["first"]
    bad.write_text(json.dumps(partial))
    with pytest.raises(ManifestError, match="no field seeds.first"):
        read_manifest(bad)
    partial = copy.deepcopy(m)
    partial["seeds"]["episodes"] = "4"
    bad.write_text(json.dumps(partial))
    with pytest.raises(ManifestError, match="seeds.episodes is '4'"):
        read_manifest(bad)
    partial = copy.deepcopy(m)
    partial["policies"] = [{"label": "greedy"}]
    bad.write_text(json.dumps(partial))
    with pytest.raises(ManifestError, match=r"policies\[0\]"):
        read_manifest(bad)
