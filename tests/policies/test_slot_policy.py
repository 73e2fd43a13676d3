"""SlotPolicy: one network for every crate slot and pantry; the safe file holds it; the fast choice is predict's."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

import eurobot_gym  # noqa: F401
import policies
from eurobot_gym.spaces import ObservationLayout
from policies.model_format import PolicyLoadError, build_policy, save_maskable_ppo
from policies.slot_policy import SlotPolicy, crate_slots_for


@pytest.fixture(scope="module")
def env():
    e = gym.make("EurobotMissionFast-v0")
    yield e
    e.close()


@pytest.fixture(scope="module")
def slot_file(env, tmp_path_factory):
    from sb3_contrib import MaskablePPO

    torch.manual_seed(0)
    model = MaskablePPO(SlotPolicy, env, policy_kwargs={"hidden": 16}, seed=0, device="cpu")
    return save_maskable_ppo(tmp_path_factory.mktemp("slot") / "slot.safetensors", model)


def _observations(env, n_matches=2):
    rng = np.random.default_rng(0)
    out = []
    for seed in range(n_matches):
        obs, _ = env.reset(seed=seed)
        done = False
        while not done:
            mask = env.unwrapped.action_masks()
            out.append((obs, mask))
            obs, _, term, trunc, _ = env.step(int(rng.choice(np.flatnonzero(mask))))
            done = term or trunc
    env.observation_space.seed(0)
    for _ in range(100):  # anywhere in the observation space, with random masks
        mask = rng.random(env.action_space.n) < 0.3
        mask[-1] = True
        out.append((env.observation_space.sample().astype(np.float32), mask))
    return out


def test_crate_slots_follow_from_the_action_count():
    assert crate_slots_for(32 + 13) == 32
    with pytest.raises(ValueError, match="no crate slots"):
        crate_slots_for(13)


def test_permuting_crate_slots_permutes_their_logits_and_nothing_else(env, slot_file):
    """A slot's number means nothing: swap two crates' slots in the observation and their logits swap."""
    policy = policies.make(f"ppo:{slot_file}", env)
    layout = ObservationLayout(32, 4)
    obs, _ = env.reset(seed=3)
    for _ in range(3):  # a few decisions in, so that several slots hold crates
        obs, *_ = env.step(int(env.action_space.n - 1))
    crates = obs[layout.crates].reshape(32, 5)
    known = np.flatnonzero(crates[:, 0] > 0.5)
    assert len(known) >= 2
    i, j = int(known[0]), int(known[-1])
    perm = np.arange(32)
    perm[[i, j]] = perm[[j, i]]
    swapped = obs.copy()
    swapped[layout.crates] = crates[perm].ravel()
    a, b = policy.logits(obs), policy.logits(swapped)
    np.testing.assert_allclose(b[:32], a[:32][perm], atol=1e-5)
    np.testing.assert_allclose(b[32:], a[32:], atol=1e-5)


def test_the_fast_choice_is_the_masked_predict_of_the_network(env, slot_file):
    for spec in (f"ppo:{slot_file}", "ppo:ppo_fast"):
        policy = policies.make(spec, env)
        for obs, mask in _observations(env):
            fast, _ = policy.predict(obs, action_masks=mask, deterministic=True)
            slow, _ = policy.network.predict(obs, deterministic=True, action_masks=mask)
            assert mask[int(fast)]
            if int(fast) != int(slow):
                # only a near-tie may differ: the distribution's mode compares float32 probabilities,
                # in which logits a few ulps apart round to the same value (the lower index wins)
                logits = policy.logits(obs)
                assert mask[int(slow)]
                assert 0.0 <= logits[int(fast)] - logits[int(slow)] <= 1e-5 * max(1.0, abs(float(logits[int(fast)])))


def test_a_slot_policy_file_round_trips_and_bad_kwargs_are_refused(env, slot_file):
    from policies.model_format import read_model_file

    content = read_model_file(slot_file)
    assert content.metadata["policy_class"] == "SlotPolicy"
    assert content.metadata["policy_kwargs"] == {"hidden": 16}
    net = build_policy(content.metadata)
    net.load_state_dict(content.policy_state(), strict=True)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(policies.make(f"ppo:{slot_file}", env).logits(obs),
                                  net.action_net(net.mlp_extractor.forward_actor(torch.as_tensor(obs[None])))[0]
                                  .detach().numpy())
    for bad, match in (({"hidden": 0}, "hidden"), ({"hidden": 16, "net_arch": [8]}, "exactly"), ({"hidden": True}, "hidden")):
        with pytest.raises(ValueError, match=match):
            build_policy({**content.metadata, "policy_kwargs": bad})
    with pytest.raises((PolicyLoadError, ValueError)):
        policies.make("ppo:/nonexistent/slot.safetensors", env)


def test_the_shipped_selector_is_a_slot_policy_that_plays_valid_actions(env):
    policy = policies.make("ppo:ppo_slot", env)
    assert policy.path.name == "ppo_slot.safetensors"
    assert policy.metadata["policy_class"] == "SlotPolicy"
    obs, _ = env.reset(seed=11)
    for _ in range(5):
        mask = env.unwrapped.action_masks()
        action, _ = policy.predict(obs, action_masks=mask)
        assert mask[int(action)]
        obs, *_ = env.step(int(action))


@pytest.mark.parametrize("spec", ["ppo:ppo_slot", "ppo:ppo_fast"])
def test_the_traced_actor_gives_the_eager_logits_bit_for_bit(env, spec, monkeypatch):
    """One observation's logits come from a TorchScript trace of the actor: the same floats as the
    modules run one by one, also in a pickled copy, and when tracing fails (the modules then run)."""
    import copy
    import pickle

    from policies.learned import _actor_of

    policy = policies.make(spec, env)
    eager = _actor_of(policy.network)
    observations = [obs for obs, _ in _observations(env, n_matches=1)]
    with torch.inference_mode():
        expected = [eager(torch.as_tensor(obs[None]))[0].numpy() for obs in observations]
    for _ in range(2):  # past TorchScript's profiling runs too
        for obs, want in zip(observations, expected):
            np.testing.assert_array_equal(policy.logits(obs), want)
    assert isinstance(policy._actor, torch.jit.ScriptModule)
    for twin in (pickle.loads(pickle.dumps(policy)), copy.deepcopy(policy)):
        assert twin._actor is None
        np.testing.assert_array_equal(twin.logits(observations[0]), expected[0])

    def no_trace(*args, **kwargs):
        raise RuntimeError("cannot trace")

    monkeypatch.setattr(torch.jit, "trace", no_trace)
    untraced = policies.make(spec, env)
    np.testing.assert_array_equal(untraced.logits(observations[-1]), expected[-1])
    assert not isinstance(untraced._actor, torch.jit.ScriptModule)
