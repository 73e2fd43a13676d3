"""The imitation warm start: cloning learns a teacher, rounds resume, the run writes its learning curve."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import eurobot_gym  # noqa: F401
import policies
from nav_core.config import ConfigError
from train.config import ImitationConfig
from policies.planner import PlannerConfig, PlannerPolicy
from train.imitation import discounted_returns, make_teacher, read_round
from train.run import load_config, main
from train.curves import read_curve

from test_train import smoke_config, write_yaml


def test_discounted_returns_restart_at_each_episode_end():
    r = np.array([1.0, 0.0, 2.0, 5.0, 1.0])
    done = np.array([False, False, True, False, True])
    np.testing.assert_allclose(discounted_returns(r, done, 0.5), [1.5, 1.0, 2.0, 5.5, 1.0])


def test_imitation_config_errors_name_the_key(tmp_path):
    with pytest.raises(ConfigError, match="imitation.teacher"):
        load_config(None, {"imitation": {"teacher": "ppo:x"}})
    with pytest.raises(ConfigError, match="imitation.beta"):
        load_config(None, {"imitation": {"beta": 1.5}})
    with pytest.raises(ConfigError, match="imitation.rounds"):
        load_config(None, {"imitation": {"rounds": 0}})
    with pytest.raises(ConfigError, match="imitation"):
        load_config(None, {"imitation": {}, "backend": "rllib"})
    assert load_config(None, {"imitation": {}, "total_timesteps": 0}).imitation == ImitationConfig()


def test_teacher_config_is_checked_and_reaches_the_planner():
    with pytest.raises(ConfigError, match="imitation.teacher_config: planner config: unknown key 'beam'"):
        load_config(None, {"imitation": {"teacher_config": {"beam": 4}}, "total_timesteps": 0})
    with pytest.raises(ConfigError, match="imitation.teacher_config: planner config: beam_width must be >= 1"):
        load_config(None, {"imitation": {"teacher_config": {"beam_width": 0}}, "total_timesteps": 0})
    with pytest.raises(ConfigError, match="imitation.teacher_config: only the planner teacher takes settings"):
        load_config(None, {"imitation": {"teacher": "heuristic", "teacher_config": {"beam_width": 4}},
                           "total_timesteps": 0})
    cfg = load_config(None, {"imitation": {"teacher_config": {"beam_width": 7, "max_generated": 900}},
                             "total_timesteps": 0}).imitation
    env = gym.make("EurobotMissionFast-v0")
    teacher = make_teacher(cfg.teacher, cfg.teacher_config, env, 0)
    assert isinstance(teacher, PlannerPolicy)
    assert (teacher.search_config.beam_width, teacher.search_config.max_generated) == (7, 900)
    assert teacher.config.fetch_branching == PlannerConfig().fetch_branching  # the rest keep the defaults
    default = make_teacher("planner", {}, env, 0)
    assert default.config == PlannerConfig()
    assert isinstance(make_teacher("heuristic", {}, env, 0), policies.HeuristicPolicy)
    env.close()


def test_a_cloned_slot_student_plays_like_its_teacher_and_a_rerun_resumes_the_rounds(tmp_path, caplog):
    """Two rounds of the heuristic's decisions on 6 matches each: the student picks the teacher's action on
    most decisions it trained on; a second run with the same config finds both rounds done and clones nothing."""
    cfg = smoke_config(tmp_path, steps=0)
    cfg.update(imitation={"teacher": "heuristic", "rounds": 2, "matches": 6, "epochs": 30, "workers": 1,
                          "learning_rate": 0.003, "batch_size": 32},
               ppo={"policy": "slot", "hidden": 32, "n_steps": 64, "batch_size": 32, "n_epochs": 1})
    path = write_yaml(tmp_path, cfg)
    assert main(["--config", str(path), "--no-progress"]) == 0
    out = tmp_path / "run"
    rounds = [read_round(out / "imitation" / f"round_{k}.npz") for k in range(2)]
    assert all(r is not None and len(r["action"]) > 0 for r in rounds)
    # round 0 is the teacher's own play: its returns add up to its scores, one per match
    assert int(rounds[0]["done"].sum()) == 6
    student = policies.make(f"ppo:{out / 'model.safetensors'}")
    data = rounds[0]
    agree = np.mean([student.choose(o, m) == a for o, m, a in zip(data["obs"], data["mask"], data["action"])])
    chance = np.mean([1.0 / m.sum() for m in data["mask"]])  # a uniform choice among the valid actions
    assert agree >= 0.7 and agree >= 4 * chance, (agree, chance)
    curve = read_curve(out)
    assert [r[3] for r in curve] == ["imitation round 0", "imitation round 1"]
    assert curve[1][0] == sum(len(r["action"]) for r in rounds)
    assert (out / "learning_curve.png").stat().st_size > 0
    # killed before PPO's first checkpoint: --resume finds both rounds complete, nothing is collected or cloned
    import shutil

    shutil.rmtree(out / "checkpoints")
    caplog.clear()
    caplog.set_level("INFO", logger="train.imitation")
    assert main(["--config", str(path), "--no-progress", "--resume"]) == 0
    messages = [r.getMessage() for r in caplog.records if r.name == "train.imitation"]
    assert sum("done before" in m for m in messages) == 2 and not any("epoch" in m for m in messages)
    np.testing.assert_array_equal(policies.make(f"ppo:{out / 'model.safetensors'}").logits(data["obs"][0]),
                                  student.logits(data["obs"][0]))
