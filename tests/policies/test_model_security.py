"""Model files never run code: crafted stable-baselines3 zips, weights and metadata carrying payloads.

Each payload, if it ran, would create a marker file; the tests assert that
the marker does not appear and that the error names the file and the reason.
"""

import base64
import json
import os
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import eurobot_gym  # noqa: F401
import policies
from policies import PolicyLoadError
from policies.model_format import FORMAT, read_model_file, write_model_file

ROOT = Path(__file__).resolve().parents[2]


class Payload:
    """Unpickling this creates ``marker`` (what an attacker's code would do instead)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def payload_b64(marker: Path) -> str:
    return base64.b64encode(pickle.dumps(Payload(marker))).decode()


@pytest.fixture(scope="module")
def legacy_zip(tmp_path_factory):
    """A real MaskablePPO zip, as stable-baselines3 writes it (pickled fields included)."""
    from sb3_contrib import MaskablePPO

    env = gym.make("EurobotMissionFast-v0")
    model = MaskablePPO("MlpPolicy", env, n_steps=64, batch_size=32, policy_kwargs={"net_arch": [32, 32]}, seed=0,
                        device="cpu")
    path = tmp_path_factory.mktemp("legacy") / "model.zip"
    model.save(path)
    env.close()
    return path


def rewrite_zip(src: Path, dst: Path, data=None, members=None) -> Path:
    """A copy of ``src`` with its ``data`` JSON replaced and members added or replaced."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w") as zout:
        for item in zin.infolist():
            if item.filename == "data" and data is not None:
                zout.writestr("data", json.dumps(data))
            elif members and item.filename in members:
                zout.writestr(item.filename, members[item.filename])
            else:
                zout.writestr(item, zin.read(item.filename))
    return dst


def zip_data(path: Path) -> dict:
    with zipfile.ZipFile(path) as zf:
        return json.loads(zf.read("data"))


def test_legacy_zip_loads_without_unpickling_and_acts_as_stable_baselines3(legacy_zip):
    from sb3_contrib import MaskablePPO

    pol = policies.make(f"ppo:{legacy_zip}")
    ref = MaskablePPO.load(legacy_zip, device="cpu")  # the trusted reference: it unpickles
    rng = np.random.default_rng(1)
    obs = rng.uniform(-1, 1, (300, 223)).astype(np.float32)
    masks = rng.random((300, 45)) < 0.4
    masks[:, -1] = True
    a, _ = pol.predict(obs, action_masks=masks)
    b, _ = ref.predict(obs, deterministic=True, action_masks=masks)
    assert np.array_equal(a, b)


def test_payload_in_a_zip_data_field_does_not_run(legacy_zip, tmp_path):
    marker = tmp_path / "pwned"
    data = zip_data(legacy_zip)
    data["ep_info_buffer"] = {":type:": "<class 'collections.deque'>", ":serialized:": payload_b64(marker)}
    data["lr_schedule"] = {":type:": "<class 'function'>", ":serialized:": payload_b64(marker)}
    evil = rewrite_zip(legacy_zip, tmp_path / "evil.zip", data=data)
    pol = policies.make(f"ppo:{evil}")  # the fields a policy needs are rebuilt from JSON; the rest is never read
    assert pol.action_space.n == 45
    assert not marker.exists()


def test_payload_in_the_policy_class_is_refused_naming_file_and_field(legacy_zip, tmp_path):
    marker = tmp_path / "pwned"
    data = zip_data(legacy_zip)
    data["policy_class"] = {":type:": "<class 'abc.ABCMeta'>", ":serialized:": payload_b64(marker),
                            "__module__": "evil"}
    evil = rewrite_zip(legacy_zip, tmp_path / "evil.zip", data=data)
    with pytest.raises(PolicyLoadError, match=r"evil\.zip.*policy_class.*trust") as info:
        policies.load(evil)
    assert "python -m policies.convert" in str(info.value)
    assert not marker.exists()


def test_payload_in_the_weights_is_refused(legacy_zip, tmp_path):
    marker = tmp_path / "pwned"
    import io

    buf = io.BytesIO()
    torch.save({"weights": Payload(marker)}, buf)
    evil = rewrite_zip(legacy_zip, tmp_path / "evil.zip", members={"policy.pth": buf.getvalue()})
    with pytest.raises(PolicyLoadError, match=r"evil\.zip.*policy\.pth"):
        policies.load(evil)
    assert not marker.exists()


def test_payload_and_bad_weights_together_run_nothing(legacy_zip, tmp_path):
    marker = tmp_path / "pwned"
    data = zip_data(legacy_zip)
    data["ep_info_buffer"] = {":type:": "<class 'collections.deque'>", ":serialized:": payload_b64(marker)}
    evil = rewrite_zip(legacy_zip, tmp_path / "evil.zip", data=data, members={"policy.pth": b"garbage"})
    with pytest.raises(PolicyLoadError, match=r"evil\.zip.*policy\.pth"):
        policies.load(evil)
    assert not marker.exists()


def test_evaluate_runs_no_payload_from_a_model_file(legacy_zip, tmp_path):
    marker = tmp_path / "pwned"
    data = zip_data(legacy_zip)
    data["ep_info_buffer"] = {":type:": "<class 'collections.deque'>", ":serialized:": payload_b64(marker)}
    data["policy_class"] = {":type:": "<class 'abc.ABCMeta'>", ":serialized:": payload_b64(marker)}
    evil = rewrite_zip(legacy_zip, tmp_path / "evil.zip", data=data)
    proc = subprocess.run([sys.executable, "-m", "evaluate", "--policies", f"ppo:{evil}", "--env",
                           "EurobotMissionFast-v0", "--episodes", "1", "--workers", "1", "--no-progress",
                           "--out", str(tmp_path / "out")], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode != 0
    assert "evil.zip" in proc.stderr and "policy_class" in proc.stderr
    assert not marker.exists()


def test_trust_loads_a_zip_only_its_pickles_describe_and_warns(tmp_path):
    from sb3_contrib import MaskablePPO

    env = gym.make("EurobotMissionFast-v0")
    model = MaskablePPO("MlpPolicy", env, n_steps=64, policy_kwargs={"net_arch": [16], "activation_fn": torch.nn.ReLU},
                        seed=0, device="cpu")
    path = tmp_path / "relu.zip"
    model.save(path)
    with pytest.raises(PolicyLoadError, match="policy_kwargs"):
        policies.load(path)
    with pytest.warns(UserWarning, match="pickle"):
        pol = policies.load(path, trust=True)
    obs, _ = env.reset(seed=0)
    mask = env.unwrapped.action_masks()
    assert int(pol.predict(obs, action_masks=mask)[0]) == int(model.predict(obs, deterministic=True,
                                                                            action_masks=mask)[0])
    # converted once (trusted), the safe file then loads with no trust and acts the same
    from policies.convert import main as convert

    assert convert([str(path), "--out", str(tmp_path / "relu.safetensors")]) == 2
    assert convert([str(path), "--trust-model", "--out", str(tmp_path / "relu.safetensors")]) == 0
    safe = policies.load(tmp_path / "relu.safetensors")
    assert int(safe.predict(obs, action_masks=mask)[0]) == int(pol.predict(obs, action_masks=mask)[0])


def test_safe_file_metadata_cannot_name_classes_or_break_shapes(tmp_path):
    good = read_model_file(policies.resolve_model_path("ppo_fast"))
    cases = {
        "policy_class": ({**good.metadata, "policy_class": "os.system"}, "policy_class"),
        "activation": ({**good.metadata, "policy_kwargs": {**good.metadata["policy_kwargs"],
                                                          "activation_fn": "builtins.eval"}}, "activation_fn"),
        "format": ({**good.metadata, "format": "pickle"}, "format"),
        "version": ({**good.metadata, "format_version": 99}, "format_version"),
        "space": ({**good.metadata, "observation_space": {"type": "Box", "shape": [10**9], "dtype": "float32",
                                                          "low": -1, "high": 1}}, "observation_space.shape"),
        "weights": ({**good.metadata, "policy_kwargs": {**good.metadata["policy_kwargs"], "net_arch": [8]}},
                    "weights do not fit"),
    }
    for name, (meta, expected) in cases.items():
        path = write_model_file(tmp_path / f"{name}.safetensors", good.tensors, meta)
        with pytest.raises(PolicyLoadError, match=rf"{name}\.safetensors.*{expected}"):
            policies.load(path)
    truncated = tmp_path / "cut.safetensors"
    truncated.write_bytes(policies.resolve_model_path("ppo_fast").read_bytes()[:5000])
    with pytest.raises(PolicyLoadError, match="cut.safetensors"):
        policies.load(truncated)
    assert good.metadata["format"] == FORMAT


def test_model_files_must_be_regular_files(tmp_path):
    fifo = tmp_path / "pipe.safetensors"
    os.mkfifo(fifo)
    with pytest.raises(PolicyLoadError, match="not a regular file"):
        policies.load(fifo)  # a FIFO would block a reader forever
    with pytest.raises(PolicyLoadError, match="not a regular file"):
        policies.load("/dev/zero")


def test_shipped_agent_is_found_by_name_from_any_folder(tmp_path):
    code = ("import gymnasium as gym, eurobot_gym, policies; env = gym.make('EurobotMissionFast-v0'); "
            "p = policies.make('ppo:ppo_fast', env); print(p.path.name, p.metadata['num_timesteps'])")
    proc = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["ppo_fast.safetensors", "75000"]
