"""ONNX selectors: the exported actor gives PyTorch's logits and the PPO policy's masked choices; clear load errors."""

import json
import sys

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

import torch  # noqa: E402

import eurobot_gym  # noqa: E402,F401
import policies  # noqa: E402
from eurobot_gym.provenance import sha256_file  # noqa: E402
from policies import PolicyLoadError  # noqa: E402
from policies.export import main as export_main  # noqa: E402
from policies.onnx_export import ExportError, actor_graph  # noqa: E402
from policies.onnx_policy import onnx_session  # noqa: E402

ENV_ID = "EurobotMissionFast-v0"
N_PARITY = 1000
REAL_EPISODES = 10


@pytest.fixture(scope="module")
def selector(tmp_path_factory):
    out = tmp_path_factory.mktemp("onnx") / "selector.onnx"
    assert export_main(["ppo:ppo_fast", "--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def env():
    e = gym.make(ENV_ID)
    yield e
    e.close()


@pytest.fixture(scope="module")
def slot_model(tmp_path_factory, env):
    """A small SlotPolicy model file (hidden 16, untrained, torch seed 0) in the safe format."""
    from sb3_contrib import MaskablePPO

    from policies.model_format import save_maskable_ppo
    from policies.slot_policy import SlotPolicy

    model = MaskablePPO(SlotPolicy, env, policy_kwargs={"hidden": 16}, seed=0, device="cpu")
    return save_maskable_ppo(tmp_path_factory.mktemp("slot") / "slot16.safetensors", model)


@pytest.fixture(scope="module")
def slot_selector(slot_model):
    out = slot_model.with_suffix(".onnx")
    assert export_main([f"ppo:{slot_model}", "--out", str(out), "--env", ENV_ID]) == 0
    return out


def torch_logits(ppo, obs: np.ndarray) -> np.ndarray:
    """The PPO network's action logits before masking, by stable-baselines3's own calls."""
    net = ppo.network
    with torch.no_grad():
        features = net.extract_features(torch.as_tensor(obs), net.pi_features_extractor)
        return net.action_net(net.mlp_extractor.forward_actor(features)).numpy()


def real_observations(env, ppo, episodes: int) -> tuple[np.ndarray, np.ndarray]:
    """Observations and masks of ``episodes`` matches the PPO agent plays (seeds 7000...)."""
    obs_list, masks = [], []
    for seed in range(7000, 7000 + episodes):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            mask = env.unwrapped.action_masks()
            obs_list.append(obs)
            masks.append(mask)
            a, _ = ppo.predict(obs, action_masks=mask)
            obs, _, term, trunc, _ = env.step(a)
            done = term or trunc
    return np.array(obs_list, dtype=np.float32), np.array(masks, dtype=bool)


def parity_set(env, ppo) -> tuple[np.ndarray, np.ndarray]:
    """N_PARITY observations and masks: those of REAL_EPISODES matches ``ppo`` plays, then random ones in the space."""
    real_obs, real_masks = real_observations(env, ppo, REAL_EPISODES)
    assert 100 <= len(real_obs) < N_PARITY
    rng = np.random.default_rng(19)
    space = env.observation_space
    space.seed(19)
    random_obs = np.array([space.sample() for _ in range(N_PARITY - len(real_obs))], dtype=np.float32)
    random_masks = rng.random((len(random_obs), env.action_space.n)) < 0.3
    random_masks[:, env.unwrapped.actions.scan] = True  # as the env's: scan is always valid
    obs = np.concatenate([real_obs, random_obs])
    masks = np.concatenate([real_masks, random_masks])
    assert len(obs) == N_PARITY
    return obs, masks


def assert_parity(onnx_policy, ppo, obs: np.ndarray, masks: np.ndarray, n_actions: int) -> None:
    """Logits within 1e-5 of PyTorch's; one at a time and as a batch, the PPO policy's masked choices."""
    ours, theirs = onnx_policy.logits(obs), torch_logits(ppo, obs)
    assert ours.shape == theirs.shape == (len(obs), n_actions)
    assert np.abs(ours - theirs).max() < 1e-5

    # one at a time, as a robot decides, and as a batch: the same choices as the PPO policy's deterministic predict
    single = np.array([int(onnx_policy.predict(o, action_masks=m)[0]) for o, m in zip(obs, masks)])
    batch, _ = onnx_policy.predict(obs, action_masks=masks)
    expected, _ = ppo.predict(obs, action_masks=masks)
    np.testing.assert_array_equal(single, expected)
    np.testing.assert_array_equal(batch, expected)
    assert masks[np.arange(len(obs)), single].all()
    # unmasked: the plain argmax of the logits
    np.testing.assert_array_equal(onnx_policy.predict(obs)[0], np.argmax(theirs, axis=1))


def test_onnx_logits_match_pytorch_and_masked_choices_agree(selector, env):
    ppo = policies.make("ppo:ppo_fast", env)
    onnx_policy = policies.make(f"onnx:{selector}", env)
    obs, masks = parity_set(env, ppo)
    assert_parity(onnx_policy, ppo, obs, masks, env.action_space.n)


def test_slot_policy_exports_with_pytorchs_logits_and_masked_choices(slot_model, slot_selector, env):
    """The SlotNetwork written as ONNX ops: on the shipped agent's match observations and random ones, as the MLP."""
    slot = policies.make(f"ppo:{slot_model}", env)
    assert type(slot.network.mlp_extractor).__name__ == "SlotNetwork"
    onnx_policy = policies.make(f"onnx:{slot_selector}", env)
    assert onnx_policy.metadata["source_model"] == f"ppo:{slot_model}"
    obs, masks = parity_set(env, policies.make("ppo:ppo_fast", env))
    assert_parity(onnx_policy, slot, obs, masks, env.action_space.n)
    import onnx

    ops = {node.op_type for node in onnx.load(slot_selector).graph.node}
    assert {"Gather", "Slice", "Sqrt", "LessOrEqual", "ReduceMax", "MatMul"} <= ops and "Gemm" in ops


def test_slot_translation_refuses_what_it_does_not_know(slot_model, env):
    import copy

    from policies.slot_policy import SlotNetwork

    net = policies.make(f"ppo:{slot_model}", env).network.mlp_extractor
    size, n = net.obs_size, net.latent_dim_pi
    odd = copy.deepcopy(net)
    odd.crate_encoder[1] = torch.nn.LayerNorm(16)
    with pytest.raises(ExportError, match=r"SlotNetwork\.crate_encoder\[1\] .*LayerNorm.*not one the ONNX translator"):
        actor_graph([odd, torch.nn.Identity()], size, n)
    extra = copy.deepcopy(net)
    extra.value_head = torch.nn.Linear(16, 1)
    with pytest.raises(ExportError, match="sub-networks .*value_head"):
        actor_graph([extra], size, n)

    class Subclass(SlotNetwork):
        pass

    sub = Subclass(net.crate_slots, 16)
    with pytest.raises(ExportError, match="not one the ONNX translator knows"):
        actor_graph([sub], size, n)
    with pytest.raises(ExportError, match="reads observations of 223 entries, the input has 222"):
        actor_graph([net], 222, n)


def test_exported_selector_plays_the_ppo_agents_episode(tmp_path, env):
    out = tmp_path / "sub" / "sel.onnx"
    assert export_main(["ppo:ppo_fast", "--out", str(out)]) == 0
    ppo = policies.make("ppo:ppo_fast", env)
    onnx_policy = policies.make(f"onnx:{out}", env)
    obs, _ = env.reset(seed=123)
    steps, done = 0, False
    while not done and steps < 40:
        mask = env.unwrapped.action_masks()
        a_onnx, _ = onnx_policy.predict(obs, action_masks=mask)
        a_ppo, _ = ppo.predict(obs, action_masks=mask)
        assert np.ndim(a_onnx) == 0 and int(a_onnx) == int(a_ppo), f"step {steps}"
        obs, _, term, trunc, _ = env.step(a_onnx)
        done = term or trunc
        steps += 1
    assert steps >= 10


def test_selector_metadata_describes_the_env_and_the_source(selector, env):
    p = policies.make(f"onnx:{selector}", env)
    meta = p.metadata
    base = env.unwrapped
    assert meta["observation_size"] == "223" and meta["action_count"] == "45"
    assert meta["env_id"] == ENV_ID  # from the model's training record
    assert meta["crate_slots"] == "32" and meta["capacity"] == str(base.layout.capacity)
    assert meta["source_model"] == "ppo:ppo_fast"
    assert meta["source_sha256"] == sha256_file(policies.resolve_model_path("ppo_fast"))
    obs_layout, act_layout = json.loads(meta["observation_layout"]), json.loads(meta["action_layout"])
    assert obs_layout["size"] == base.layout.size and obs_layout["fields"]["crates"] == [8, 8 + 5 * 32]
    assert obs_layout["fields"]["opponent"] == [base.layout.opponent.start, base.layout.opponent.stop]
    assert act_layout["scan"] == base.actions.scan == 44 and act_layout["deliver_to_pantry"] == [32, 42]
    assert policies.model_files(f"onnx:{selector}") == [selector]


def test_predict_shapes_and_sampling_keep_to_the_mask(selector, env):
    p = policies.make(f"onnx:{selector}", env, seed=3)
    obs, _ = env.reset(seed=5)
    mask = env.unwrapped.action_masks()
    a, state = p.predict(obs, action_masks=mask)
    assert np.ndim(a) == 0 and state is None
    batch, _ = p.predict(np.stack([obs] * 50), action_masks=np.stack([mask] * 50), deterministic=False)
    assert batch.shape == (50,) and mask[batch].all()
    with pytest.raises(ValueError, match="expects"):
        p.predict(obs[:-1])


def test_load_errors_name_the_problem(tmp_path, selector, env):
    with pytest.raises(PolicyLoadError, match="does not exist"):
        policies.make(f"onnx:{tmp_path / 'missing.onnx'}", env)
    text = tmp_path / "notes.onnx"
    text.write_text("not a model")
    with pytest.raises(PolicyLoadError, match="notes.onnx.*not an ONNX model"):
        policies.make(f"onnx:{text}", env)
    with pytest.raises(PolicyLoadError, match="not a regular file"):
        policies.make(f"onnx:{tmp_path}", env)
    # another crate_slots setting: another observation size
    small = gym.make(ENV_ID, config={"task_manager": {"crate_slots": 16}})
    with pytest.raises(PolicyLoadError, match="observations of size 223.*crate_slots=32.*the env gives shape \\(143,\\)"):
        policies.make(f"onnx:{selector}", small)
    small.close()


def test_a_foreign_onnx_model_is_refused(tmp_path, env):
    import onnx
    from onnx import TensorProto, helper

    graph = helper.make_graph([helper.make_node("Identity", ["observation"], ["logits"])], "g",
                              [helper.make_tensor_value_info("observation", TensorProto.FLOAT, ["batch", 223])],
                              [helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["batch", 223])])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "foreign.onnx"
    onnx.save(model, path)
    with pytest.raises(PolicyLoadError, match="without eurobot-gym selector metadata"):
        policies.make(f"onnx:{path}", env)


def test_a_selector_cannot_read_files_beside_it(tmp_path, selector):
    """Weights stored as "external data" would be read from a path the file names: loading from bytes reads none."""
    import onnx
    from onnx import TensorProto

    model = onnx.load(selector)
    secret = tmp_path / "secret.bin"
    secret.write_bytes(np.arange(45, dtype=np.float32).tobytes())
    bias = next(t for t in model.graph.initializer if list(t.dims) == [45])
    bias.ClearField("raw_data")
    bias.data_location = TensorProto.EXTERNAL
    for key, value in (("location", "secret.bin"), ("offset", "0"), ("length", str(45 * 4))):
        entry = bias.external_data.add()
        entry.key, entry.value = key, value
    path = tmp_path / "external.onnx"
    path.write_bytes(model.SerializeToString())
    with pytest.raises(PolicyLoadError, match="external.onnx"):
        policies.make(f"onnx:{path}")


def test_missing_onnxruntime_says_which_extra_to_install(monkeypatch, selector):
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime now raises ImportError
    with pytest.raises(PolicyLoadError, match=r"onnxruntime.*pip install 'eurobot-gym\[onnx\]'"):
        policies.make(f"onnx:{selector}")


@pytest.mark.parametrize("activation", [torch.nn.Tanh(), torch.nn.ReLU(), torch.nn.ELU(0.7), torch.nn.LeakyReLU(0.05),
                                        torch.nn.Sigmoid(), torch.nn.SiLU(), torch.nn.GELU()],
                         ids=lambda m: type(m).__name__)
def test_translator_gives_torchs_outputs_for_every_known_activation(activation):
    torch.manual_seed(0)
    layers = [torch.nn.Linear(7, 16), activation, torch.nn.Identity(), torch.nn.Linear(16, 5, bias=False)]
    graph = actor_graph(layers, 7, 5)
    from onnx import helper

    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    session = onnx_session(model.SerializeToString(), "test model")
    x = np.random.default_rng(1).normal(0.0, 2.0, (64, 7)).astype(np.float32)
    with torch.no_grad():
        expected = torch.nn.Sequential(*layers)(torch.from_numpy(x)).numpy()
    got = session.run(["logits"], {"observation": x})[0]
    assert np.abs(got - expected).max() < 1e-5


def test_translator_refuses_what_it_does_not_know():
    with pytest.raises(ExportError, match="layer 1 .*LayerNorm"):
        actor_graph([torch.nn.Linear(4, 8), torch.nn.LayerNorm(8), torch.nn.Linear(8, 3)], 4, 3)
    with pytest.raises(ExportError, match="last layer gives 8 outputs, the action space has 3"):
        actor_graph([torch.nn.Linear(4, 8)], 4, 3)
    with pytest.raises(ExportError, match="takes 5 features"):
        actor_graph([torch.nn.Linear(5, 3)], 4, 3)


def test_export_cli_refuses_scripted_policies_and_bad_env_ids(tmp_path, capsys):
    assert export_main(["greedy", "--out", str(tmp_path / "g.onnx")]) == 2
    assert "only learned policies" in capsys.readouterr().err
    assert export_main(["ppo:ppo_fast", "--out", str(tmp_path / "g.onnx"), "--env", "Nope-v0"]) == 2
    assert "unknown env id 'Nope-v0'" in capsys.readouterr().err
    assert export_main(["ppo:no_such_model", "--out", str(tmp_path / "g.onnx")]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_exporting_an_rllib_module_without_ray_names_the_extra(tmp_path, capsys):
    import importlib.util

    if importlib.util.find_spec("ray") is not None:
        pytest.skip("Ray is installed: tests/scale/test_rllib_onnx.py exports RLlib modules")
    assert export_main([f"rllib:{tmp_path}", "--out", str(tmp_path / "r.onnx")]) == 2
    assert "needs Ray RLlib: pip install -e '.[scale]'" in capsys.readouterr().err


def test_evaluate_names_a_selector_by_its_file_and_resolves_its_path(tmp_path, monkeypatch):
    from evaluate.cli import _absolute
    from evaluate.runner import policy_label

    assert policy_label("onnx:out/selector.onnx") == "onnx:selector"
    monkeypatch.chdir(tmp_path)
    assert _absolute("onnx:sel.onnx") == f"onnx:{tmp_path.resolve() / 'sel.onnx'}"


@pytest.mark.parametrize("which", ["selector", "slot_selector"])
def test_running_a_selector_needs_no_torch(which, request):
    """A robot runs a selector (MLP or SlotPolicy) with numpy and onnxruntime: loading and predicting import no torch."""
    import subprocess
    from pathlib import Path

    selector = request.getfixturevalue(which)

    code = (
        "import sys, numpy as np, policies\n"
        f"p = policies.make('onnx:{selector}')\n"
        "a, _ = p.predict(np.zeros(223, dtype=np.float32), action_masks=np.ones(45, dtype=bool))\n"
        "assert 0 <= int(a) < 45\n"
        "bad = [m for m in ('torch', 'stable_baselines3', 'sb3_contrib', 'onnx') if m in sys.modules]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=Path(__file__).resolve().parents[2])


def test_a_mask_that_allows_nothing_is_an_error(selector):
    p = policies.make(f"onnx:{selector}")
    with pytest.raises(ValueError, match="allows no action"):
        p.predict(np.zeros(223, dtype=np.float32), action_masks=np.zeros(45, dtype=bool))


def test_metadata_that_contradicts_the_graph_is_refused(tmp_path, selector):
    import onnx

    model = onnx.load(selector)
    for prop in model.metadata_props:
        if prop.key == "action_count":
            prop.value = "46"
    path = tmp_path / "lying.onnx"
    path.write_bytes(model.SerializeToString())
    with pytest.raises(PolicyLoadError, match="output 'logits' has shape \\['batch', 45\\]; its metadata says \\[batch, 46\\]"):
        policies.make(f"onnx:{path}")
