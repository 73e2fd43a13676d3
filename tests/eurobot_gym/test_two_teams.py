"""Two teams on one table: the PettingZoo env, the two-team core's determinism and stepping, a policy as
the single-agent env's opponent (the same episode as the two-team env with that policy on the other agent)."""

import copy
import pickle

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym
import policies
from eurobot_gym import opponent as opponent_module
from eurobot_gym.opponent import AgentView
from eurobot_gym.rules import Team
from nav_core.config import ConfigError

FAST = "EurobotMissionFast-v0"


def valid_choice(rng, mask):
    """A valid action drawn by ``rng``, park left out mostly (it holds until the end of the match)."""
    valid = np.flatnonzero(mask)
    park = len(mask) - 2
    pool = valid[valid != park] if rng.random() > 0.02 or len(valid) == 1 else valid
    return int(rng.choice(pool))


def play_two_teams(env, seed, choose, max_steps=1000):
    """Every step of an episode of the parallel env: (actions, observations, rewards, terminations,
    truncations, infos); ``choose(agent, obs, info)`` gives the action of each agent that must act."""
    obs, infos = env.reset(seed=seed)
    out = []
    for _ in range(max_steps):
        actions = {a: choose(a, obs[a], infos[a]) for a in env.agents if infos[a]["must_act"]}
        obs, rewards, terms, truncs, infos = env.step(actions)
        out.append((actions, obs, rewards, terms, truncs, infos))
        if not env.agents:
            break
    return out


def random_chooser(seed):
    rngs = {a: np.random.default_rng([seed, k]) for k, a in enumerate(eurobot_gym.parallel.AGENTS)}
    return lambda agent, obs, info: valid_choice(rngs[agent], info["action_mask"])


def assert_same(x, y, where=()):
    """Equal, bit for bit (arrays: dtype and bytes; floats: ==), recursively."""
    if isinstance(x, np.ndarray):
        assert isinstance(y, np.ndarray) and x.dtype == y.dtype and np.array_equal(x, y), where
    elif isinstance(x, dict):
        assert isinstance(y, dict) and x.keys() == y.keys(), where
        for k in x:
            assert_same(x[k], y[k], (*where, k))
    elif isinstance(x, (list, tuple)):
        assert type(x) is type(y) and len(x) == len(y), where
        for k, (a, b) in enumerate(zip(x, y)):
            assert_same(a, b, (*where, k))
    else:
        assert x == y and type(x) is type(y), (where, x, y)


# --- PettingZoo ---

def test_the_parallel_env_passes_pettingzoo_api_test():
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_api_test

    env = eurobot_gym.parallel_env(FAST)
    parallel_api_test(env, num_cycles=1000)
    assert env.possible_agents == ["blue", "yellow"]
    assert env.observation_space("blue").shape == gym.make(FAST).observation_space.shape


def test_the_parallel_env_passes_pettingzoo_seed_test():
    pytest.importorskip("pettingzoo")
    from pettingzoo.test import parallel_seed_test

    parallel_seed_test(lambda: eurobot_gym.parallel_env(FAST), num_cycles=500)


# --- the two-team core ---

@pytest.mark.parametrize("env_id", [FAST, pytest.param("EurobotMission-v0", marks=pytest.mark.slow)])
def test_same_seed_and_actions_give_the_same_two_team_episode_bit_for_bit(env_id):
    pytest.importorskip("pettingzoo")
    a = play_two_teams(eurobot_gym.parallel_env(env_id), 4, random_chooser(4))
    b = play_two_teams(eurobot_gym.parallel_env(env_id), 4, random_chooser(4))
    assert a[-1][3] == {"blue": True, "yellow": True}  # the match ran to its end
    assert_same(a, b)
    # the options ended at different times: some steps asked only one agent
    assert any(len(step[0]) == 1 for step in a[1:])
    # each agent's return is its final score
    for agent in ("blue", "yellow"):
        assert sum(step[2][agent] for step in a) == a[-1][5][agent]["score"]
    c = play_two_teams(eurobot_gym.parallel_env(env_id), 5, random_chooser(4))
    assert not np.array_equal(a[0][1]["blue"], c[0][1]["blue"]) or a[-1][5] != c[-1][5]


def test_a_step_runs_until_an_option_ends_and_only_those_agents_act():
    pytest.importorskip("pettingzoo")
    env = eurobot_gym.parallel_env(FAST)
    obs, infos = env.reset(seed=2)
    assert all(infos[a]["must_act"] for a in env.agents) and infos["blue"]["agents_to_act"] == ["blue", "yellow"]
    scan = env.action_space("blue").n - 1
    park = scan - 1
    # blue parks (holds until 100 s), yellow scans (one turn): yellow's option ends first
    obs, rewards, terms, truncs, infos = env.step({"blue": park, "yellow": scan})
    assert infos["yellow"]["must_act"] and not infos["blue"]["must_act"]
    assert infos["blue"]["agents_to_act"] == ["yellow"]
    assert infos["yellow"]["option_outcome"] == "reached" and infos["yellow"]["option"] == "scan"
    assert infos["blue"]["option_outcome"] == "running" and infos["blue"]["option"] == "park"
    t = infos["yellow"]["sim_time_s"]
    assert t > 0 and infos["blue"]["option_duration_s"] == pytest.approx(t)
    # blue's action is ignored while its option runs (but must be in its space)
    with pytest.raises(ValueError, match="outside the action space"):
        env.step({"blue": 10_000, "yellow": scan})
    obs, rewards, terms, truncs, infos = env.step({"blue": 0, "yellow": scan})
    assert infos["blue"]["option"] == "park" and infos["yellow"]["sim_time_s"] > t
    # one that must act and is not given an action is an error
    with pytest.raises(ValueError, match="yellow must act"):
        env.step({"blue": 0})
    # to the end: blue parked all along, so both end together at 100 s
    while env.agents:
        obs, rewards, terms, truncs, infos = env.step({"yellow": scan})
    assert terms == {"blue": True, "yellow": True}
    assert infos["blue"]["option_outcome"] == "reached" and infos["blue"]["sim_time_s"] == pytest.approx(100.0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_each_agent_sees_its_own_colour_as_ours():
    pytest.importorskip("pettingzoo")
    env = eurobot_gym.parallel_env(FAST)
    obs, infos = env.reset(seed=0)
    layout = env.layout
    blue, yellow = layout.decode(obs["blue"]), layout.decode(obs["yellow"])
    assert blue.x > 1.5 > yellow.x  # the blue nest is on the right, the yellow one on the left
    assert infos["blue"]["score"] == infos["yellow"]["opponent_score"]
    assert env.match.stacks[Team.YELLOW].world_model.team is Team.YELLOW


# --- a policy as the opponent ---

@pytest.mark.parametrize("env_id", [FAST, pytest.param("EurobotMission-v0", marks=pytest.mark.slow)])
def test_the_single_agent_env_with_a_policy_opponent_is_the_two_team_core_with_that_policy(env_id):
    pytest.importorskip("pettingzoo")
    seed = 3
    single = gym.make(env_id, config={"opponent": "heuristic"})
    rng = np.random.default_rng(11)
    obs, info = single.reset(seed=seed)
    ours = [(None, obs, 0.0, info)]
    done = False
    while not done:
        a = valid_choice(rng, single.unwrapped.action_masks())
        obs, reward, term, trunc, info = single.step(a)
        ours.append((a, obs, reward, info))
        done = term or trunc
    assert info["opponent_score"] > 0  # the heuristic opponent scored

    two = eurobot_gym.parallel_env(env_id)
    yellow = policies.make("heuristic", AgentView.of(two.config, Team.YELLOW))
    blue_actions = iter(step[0] for step in ours[1:])
    first = [True]

    def choose(agent, o, inf):
        if agent == "blue":
            return next(blue_actions)
        a, _ = yellow.predict(o, episode_start=np.array([first[0]]), action_masks=inf["action_mask"])
        first[0] = False
        return int(a)

    steps = play_two_teams(two, seed, choose)
    # blue's decision points: the reset, then each step where blue must act (and the last)
    obs0, infos0 = two.reset(seed=seed)
    assert_same(obs0["blue"], ours[0][1])
    blue_points, reward = [], 0.0
    for actions, o, rewards, terms, truncs, infos in steps:
        reward += rewards["blue"]
        if infos["blue"]["must_act"] or terms["blue"] or truncs["blue"]:
            blue_points.append((o["blue"], reward, infos["blue"]))
            reward = 0.0
    assert len(blue_points) == len(ours) - 1
    for (o, r, inf), (_, o1, r1, inf1) in zip(blue_points, ours[1:]):
        assert_same(o, o1)
        assert r == r1
        for key in ("score", "opponent_score", "sim_time_s", "option_outcome", "option_duration_s", "action_mask",
                    "option", "recoveries_total", "localization_error_m", "collisions"):
            assert_same(inf[key], inf1[key], key)


def test_policy_opponents_play_and_a_random_one_is_the_same_for_the_same_seed():
    env = gym.make(FAST, config={"opponent": "random"})

    def episode(seed):
        obs, info = env.reset(seed=seed)
        out, done = [obs], False
        while not done:
            obs, reward, term, trunc, info = env.step(int(np.flatnonzero(env.unwrapped.action_masks())[0]))
            out.append((obs, reward, info["opponent_score"], info["sim_time_s"]))
            done = term or trunc
        return out

    a, b = episode(6), episode(6)
    assert_same(a, b)
    assert env.unwrapped.match.stacks[Team.YELLOW].stats.options > 3  # the random opponent chose options


def test_an_opponent_policy_object_can_be_passed():
    base = gym.make(FAST).unwrapped
    seat = AgentView.of(base.config, Team.YELLOW)
    assert seat.unwrapped is seat and seat.config.world.team is Team.YELLOW
    env = gym.make(FAST, opponent_policy=policies.make("planner", seat))
    env.reset(seed=1)
    env.step(env.action_space.n - 1)
    assert env.unwrapped.match.stacks[Team.YELLOW].stats.options >= 1
    with pytest.raises(ValueError, match="not both"):
        gym.make(FAST, opponent_policy=policies.make("random", seat), opponent_strategy=lambda view: None)


@pytest.mark.parametrize("spec, match", [
    ("bogus", "neither a scripted opponent"),
    ("ppo:/no/such/model", "does not exist"),
    ("", "must be 'greedy', 'none' or a policy spec"),
    (3, "opponent"),
])
def test_a_bad_opponent_spec_is_an_error_naming_the_key(spec, match):
    with pytest.raises(ConfigError, match=match) as err:
        gym.make(FAST, config={"opponent": spec})
    assert err.value.key == "opponent"


def test_a_policy_opponent_without_the_factory_says_what_to_do(monkeypatch):
    monkeypatch.setattr(opponent_module, "_factory", [])
    with pytest.raises(ConfigError, match="import policies") as err:
        gym.make(FAST, config={"opponent": "heuristic"})
    assert err.value.key == "opponent"
    gym.make(FAST, config={"opponent": "none"})  # the scripted ones need no factory


def test_a_scripted_opponent_fault_with_a_policy_opponent_is_an_error():
    with pytest.raises(ConfigError) as err:
        gym.make(FAST, config={"opponent": "heuristic", "faults": {"opponent": {"behaviour": "ram"}}})
    assert err.value.key == "faults.opponent.behaviour"
    pytest.importorskip("pettingzoo")
    with pytest.raises(ConfigError) as err:
        eurobot_gym.parallel_env(FAST, config={"faults": {"opponent": {"behaviour": "block"}}}).reset(seed=0)
    assert err.value.key == "faults.opponent.behaviour"


@pytest.mark.parametrize("env_id", [FAST, pytest.param("EurobotMission-v0", marks=pytest.mark.slow)])
def test_a_copy_with_the_opponent_policy_mid_option_steps_on_bit_for_bit(env_id):
    env = gym.make(env_id, config={"opponent": "random"}, render_mode="rgb_array").unwrapped
    env.reset(seed=0)
    while env.sim.time < 40.0:
        env.step(int(np.flatnonzero(env.action_masks())[-1]))
    assert env.match.option_running()  # the opponent's option is under way: the copy replays the match

    def play(e):
        out, done = [], False
        while not done:
            obs, reward, term, trunc, info = e.step(int(np.flatnonzero(e.action_masks())[-1]))
            out.append((obs, reward, term, trunc, info, list(e.option_frames)))
            done = term or trunc
        return out

    deep, unpickled = copy.deepcopy(env), pickle.loads(pickle.dumps(env))
    assert deep.sim is deep.match.stacks[Team.BLUE] and unpickled.sim is unpickled.match.stacks[Team.BLUE]
    assert deep.sim.frame_hook.__self__ is deep  # the copy's frames go to the copy
    original = play(env)
    assert_same(original, play(deep))
    assert_same(original, play(unpickled))


def test_a_two_team_env_copied_mid_episode_steps_on_bit_for_bit():
    pytest.importorskip("pettingzoo")
    env = eurobot_gym.parallel_env(FAST)
    choose = random_chooser(9)
    obs, infos = env.reset(seed=9)
    for _ in range(12):
        obs, rewards, terms, truncs, infos = env.step(
            {a: choose(a, obs[a], infos[a]) for a in env.agents if infos[a]["must_act"]})
    assert env.match.option_running()
    twin, unpickled = copy.deepcopy(env), pickle.loads(pickle.dumps(env))

    def play_on(e):
        choose, o, inf, out = random_chooser(10), obs, infos, []
        while e.agents:
            o, r, t, tr, inf = e.step({a: choose(a, o[a], inf[a]) for a in e.agents if inf[a]["must_act"]})
            out.append((o, r, t, tr, inf))
        return out

    original = play_on(env)
    assert_same(original, play_on(twin))
    assert_same(original, play_on(unpickled))


def _first_action_episode(env, seed):
    obs, info = env.reset(seed=seed)
    out, done = [obs], False
    while not done:
        obs, reward, term, trunc, info = env.step(int(np.flatnonzero(env.unwrapped.action_masks())[0]))
        out.append((obs, reward, info["score"], info["opponent_score"], info["sim_time_s"]))
        done = term or trunc
    return out


def test_an_opponent_pool_draws_per_seed_and_plays_the_drawn_opponent_bit_for_bit():
    pool = {"opponent_pool": {"specs": ["greedy", "heuristic", "none"], "weights": [2.0, 1.0, 1.0]}}
    env = gym.make(FAST, config=pool)
    drawn = []
    for seed in range(60):
        env.reset(seed=seed)
        drawn.append(env.unwrapped.opponent_spec)
    counts = {spec: drawn.count(spec) for spec in ("greedy", "heuristic", "none")}
    assert set(drawn) == set(counts) and counts["greedy"] > max(counts["heuristic"], counts["none"])
    assert env.unwrapped.opponent_pool == (("greedy", 0.5), ("heuristic", 0.25), ("none", 0.25))
    # the same seed draws the same opponent, and the episode is the one that opponent alone plays
    for seed in (drawn.index("heuristic"), drawn.index("greedy")):
        a = _first_action_episode(env, seed)
        spec = env.unwrapped.opponent_spec
        assert spec == drawn[seed]
        assert_same(a, _first_action_episode(gym.make(FAST, config={"opponent": spec}), seed))
    # unseeded resets go on drawing from the seeded stream
    def next_draws(seed):
        env.reset(seed=seed)
        out = []
        for _ in range(8):
            env.reset()
            out.append(env.unwrapped.opponent_spec)
        return out

    assert next_draws(5) == next_draws(5) and len(set(next_draws(5))) > 1


def test_the_pool_can_change_between_episodes():
    env = gym.make(FAST, config={"opponent_pool": {"specs": ["none"]}})
    env.reset(seed=0)
    assert env.unwrapped.opponent_spec == "none"
    env.unwrapped.set_opponent_pool(["heuristic"])
    env.reset(seed=0)
    assert env.unwrapped.opponent_spec == "heuristic" and env.unwrapped.opponent_policy is not None
    with pytest.raises(ConfigError) as err:
        env.unwrapped.set_opponent_pool(["heuristic", "bogus"])
    assert err.value.key == "opponent_pool.specs"
    assert env.unwrapped.opponent_pool == (("heuristic", 1.0),)  # a refused pool leaves the last one


@pytest.mark.parametrize("config, key", [
    ({"opponent_pool": {"specs": ["bogus"]}}, "opponent_pool.specs"),
    ({"opponent_pool": {"specs": [""]}}, "opponent_pool.specs"),
    ({"opponent_pool": {"specs": ["greedy", "none"], "weights": [1.0]}}, "opponent_pool.weights"),
    ({"opponent_pool": {"specs": ["greedy"], "weights": [-1.0]}}, "opponent_pool.weights"),
    ({"opponent_pool": {"specs": ["greedy", "none"], "weights": [0.0, 0.0]}}, "opponent_pool.weights"),
    ({"opponent_pool": {"specs": ["greedy"]}, "opponent": "heuristic"}, "opponent_pool"),
    ({"opponent_pool": {"specs": ["heuristic"]}, "faults": {"opponent": {"behaviour": "ram"}}},
     "faults.opponent.behaviour"),
])
def test_a_bad_opponent_pool_is_an_error_naming_the_key(config, key):
    with pytest.raises(ConfigError) as err:
        gym.make(FAST, config=config)
    assert err.value.key == key
    with pytest.raises(ValueError, match="not both"):
        gym.make(FAST, config={"opponent_pool": {"specs": ["greedy"]}}, opponent_strategy=lambda view: None)
