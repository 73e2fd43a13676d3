"""Training configuration: one frozen dataclass, loaded from YAML with key-path errors."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

from nav_core.config import ConfigError, require_non_negative, require_positive, require_range

__all__ = ["ImitationConfig", "PPOConfig", "RLlibConfig", "SelfPlayConfig", "TrainConfig"]


@dataclass(frozen=True)
class PPOConfig:
    """MaskablePPO hyperparameters (stable-baselines3 names).

    learning_rate; n_steps: rollout length per env [decisions]; batch_size;
    n_epochs; gamma: discount per decision; gae_lambda; clip_range;
    ent_coef; vf_coef; max_grad_norm; policy: "mlp" (sb3's MlpPolicy over
    the flat observation) or "slot" (:class:`policies.slot_policy.SlotPolicy`:
    one network shared by every crate slot and every pantry); net_arch:
    hidden layer sizes of the MLP's policy and value networks; hidden: the
    slot network's width.
    """

    learning_rate: float = 3e-4
    n_steps: int = 256
    batch_size: int = 128
    n_epochs: int = 8
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    net_arch: tuple[int, ...] = (256, 256)
    policy: Literal["mlp", "slot"] = "mlp"
    hidden: int = 64

    def __post_init__(self) -> None:
        require_positive("learning_rate", self.learning_rate)
        require_range("hidden", self.hidden, 1, 4096)
        require_range("n_steps", self.n_steps, 8, 1_000_000)
        require_range("batch_size", self.batch_size, 2, 1_000_000)
        require_range("n_epochs", self.n_epochs, 1, 1000)
        require_range("gamma", self.gamma, 0.0, 1.0)
        require_range("gae_lambda", self.gae_lambda, 0.0, 1.0)
        require_positive("clip_range", self.clip_range)
        require_non_negative("ent_coef", self.ent_coef)
        require_non_negative("vf_coef", self.vf_coef)
        require_positive("max_grad_norm", self.max_grad_norm)
        if not self.net_arch or any(n <= 0 for n in self.net_arch):
            raise ConfigError("net_arch", f"must be a list of positive layer sizes (got {list(self.net_arch)})")


@dataclass(frozen=True)
class SelfPlayConfig:
    """Snapshots of the agent as opponents (sb3 backend): every ``snapshot_freq`` decisions the
    policy being trained is written to ``<out_dir>/opponents/snapshot_<steps>.safetensors`` and
    the training envs draw their opponent from a pool (``opponent_pool`` of the env) of the
    run's own opponent(s) and the newest ``keep`` snapshots, the snapshots together with odds
    ``share`` [-] (equal among them), the run's opponents the rest.
    """

    snapshot_freq: int = 20_000
    keep: int = 5
    share: float = 0.5

    def __post_init__(self) -> None:
        require_range("snapshot_freq", self.snapshot_freq, 1, 10**9)
        require_range("keep", self.keep, 1, 1000)
        require_range("share", self.share, 0.0, 1.0)


@dataclass(frozen=True)
class ImitationConfig:
    """The imitation warm start before PPO (:mod:`train.imitation`): behaviour cloning, then DAgger rounds.

    teacher: the policy imitated (a ``policies.make`` name: planner,
    heuristic, greedy); teacher_config: the teacher's own settings, for the
    planner only (:class:`policies.planner.PlannerConfig` keys such as
    ``beam_width``; empty: the planner policy's defaults); rounds: data rounds (round 0: the teacher plays;
    later ones: the student plays and the teacher labels) [-]; matches: per
    round [-]; beta: probability that the teacher takes a decision over in
    rounds after the first [-]; epochs: passes over all data per round [-];
    learning_rate, batch_size: of the cloning (Adam); value_coef: weight of
    the critic's least-squares loss on discounted returns, in units of the
    largest return [-]; workers:
    processes that play the matches [-]; data_seed: the first match's seed
    for training seed 0 (held apart from the evaluation seeds; each training
    seed adds 100,000, so two seeds' runs see different matches) [-].
    """

    teacher: str = "planner"
    teacher_config: dict[str, Any] = field(default_factory=dict)
    rounds: int = 3
    matches: int = 300
    beta: float = 0.5
    epochs: int = 30
    learning_rate: float = 1e-3
    batch_size: int = 256
    value_coef: float = 0.5
    workers: int = 2
    data_seed: int = 200_000

    def __post_init__(self) -> None:
        if not isinstance(self.teacher, str) or not self.teacher or self.teacher.startswith(("ppo:", "rllib:")):
            raise ConfigError("teacher", f"must name a scripted policy: planner, heuristic or greedy (got {self.teacher!r})")
        if self.teacher_config:
            if self.teacher != "planner":
                raise ConfigError("teacher_config", f"only the planner teacher takes settings (teacher: {self.teacher})")
            from policies.planner import PlannerConfig

            try:
                PlannerConfig.from_mapping(self.teacher_config)
            except (TypeError, ValueError) as err:
                raise ConfigError("teacher_config", str(err)) from None
        require_range("rounds", self.rounds, 1, 100)
        require_range("matches", self.matches, 1, 1_000_000)
        require_range("beta", self.beta, 0.0, 1.0)
        require_range("epochs", self.epochs, 1, 10_000)
        require_positive("learning_rate", self.learning_rate)
        require_range("batch_size", self.batch_size, 1, 1_000_000)
        require_non_negative("value_coef", self.value_coef)
        require_range("workers", self.workers, 1, 64)
        require_range("data_seed", self.data_seed, 0, 2**31 - 1)


@dataclass(frozen=True)
class RLlibConfig:
    """What only the RLlib backend (``--backend rllib``) reads; the PPO hyperparameters are ``ppo``'s.

    num_env_runners: Ray actors that step envs (0: the driver samples itself);
    num_envs_per_env_runner: envs each runner steps in lockstep;
    num_cpus_per_env_runner: CPUs Ray reserves for each runner;
    sample_timeout_s: how long the driver waits for one batch of samples [s].
    The rollout of one update is ``ppo.n_steps`` decisions per env, as in
    stable-baselines3: ``train_batch_size = n_steps * runners * envs``.
    """

    num_env_runners: int = 2
    num_envs_per_env_runner: int = 1
    num_cpus_per_env_runner: float = 1.0
    sample_timeout_s: float = 600.0

    def __post_init__(self) -> None:
        require_range("num_env_runners", self.num_env_runners, 0, 4096)
        require_range("num_envs_per_env_runner", self.num_envs_per_env_runner, 1, 256)
        require_range("num_cpus_per_env_runner", self.num_cpus_per_env_runner, 0.0, 256.0)
        require_positive("sample_timeout_s", self.sample_timeout_s)

    def total_envs(self) -> int:
        return max(1, self.num_env_runners) * self.num_envs_per_env_runner


@dataclass(frozen=True)
class TrainConfig:
    """One training run.

    env_id: the env trained on; eval_env_id: the env of the periodic
    evaluation (held-out seeds from eval_seed); env_config: overrides of the
    env's config tree (as for gymnasium.make); total_timesteps [decisions];
    n_envs: parallel training envs (SubprocVecEnv when > 1); seed: seeds
    everything (torch, numpy, the envs); eval_freq, checkpoint_freq
    [decisions, summed over envs]; eval_episodes: per evaluation;
    final_eval_env_id, final_eval_episodes: the evaluation written next to
    the model at the end; out_dir: where the run is written; backend:
    "sb3" (stable-baselines3 MaskablePPO, local processes) or "rllib" (Ray
    RLlib PPO with action masking; the ``scale`` extra), also set by
    ``--backend``; rllib: the RLlib backend's own settings; imitation: an
    imitation warm start before PPO (None: PPO from scratch; with it,
    total_timesteps may be 0 for the cloned student alone; sb3 backend);
    opponent: what the agent trains and is evaluated against, the env's
    ``opponent`` key ("greedy": the scripted seed task manager, "none", or a
    policy spec such as "heuristic", "planner", "random" or "ppo:PATH"
    playing a second full robot stack), set in ``env_config`` (giving both
    ``opponent`` and ``env_config.opponent``, different, is an error; an
    ``env_config.opponent_pool`` draws one per episode instead); self_play:
    snapshots of the agent added to the training envs' opponents
    (:class:`SelfPlayConfig`; None: off).
    """

    env_id: str = "EurobotMissionFast-v0"
    eval_env_id: str = "EurobotMissionFast-v0"
    env_config: dict[str, Any] = field(default_factory=dict)
    total_timesteps: int = 100_000
    n_envs: int = 2
    seed: int = 0
    eval_freq: int = 10_000
    eval_episodes: int = 10
    eval_seed: int = 50_000
    checkpoint_freq: int = 10_000
    final_eval_env_id: str = "EurobotMission-v0"
    final_eval_episodes: int = 20
    out_dir: str = "runs/ppo"
    device: Literal["cpu", "auto"] = "cpu"
    ppo: PPOConfig = field(default_factory=PPOConfig)
    backend: Literal["sb3", "rllib"] = "sb3"
    rllib: RLlibConfig = field(default_factory=RLlibConfig)
    imitation: ImitationConfig | None = None
    opponent: str = "greedy"
    self_play: SelfPlayConfig | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.opponent, str) or not self.opponent.strip():
            raise ConfigError("opponent", f"must be 'greedy', 'none' or a policy spec (got {self.opponent!r})")
        in_env = self.env_config.get("opponent")
        if self.opponent != "greedy":
            if in_env is not None and in_env != self.opponent:
                raise ConfigError("opponent", f"{self.opponent!r} disagrees with env_config.opponent {in_env!r}: "
                                              f"give one of them")
            object.__setattr__(self, "env_config", {**self.env_config, "opponent": self.opponent})
        elif isinstance(in_env, str):  # the env_config's opponent is the run's
            object.__setattr__(self, "opponent", in_env)
        require_range("total_timesteps", self.total_timesteps, 0 if self.imitation is not None else 1, 10**9)
        if self.imitation is not None and self.backend != "sb3":
            raise ConfigError("imitation", "the imitation warm start runs on the sb3 backend only (backend: sb3)")
        if self.self_play is not None and self.backend != "sb3":
            raise ConfigError("self_play", "snapshots as opponents run on the sb3 backend only (backend: sb3)")
        require_range("n_envs", self.n_envs, 1, 64)
        require_range("eval_freq", self.eval_freq, 1, 10**9)
        require_range("eval_episodes", self.eval_episodes, 0, 10**6)
        require_range("checkpoint_freq", self.checkpoint_freq, 1, 10**9)
        require_range("final_eval_episodes", self.final_eval_episodes, 0, 10**6)
        if not self.out_dir:
            raise ConfigError("out_dir", "must not be empty")
        from eurobot_gym.registration import ENV_IDS

        for key in ("env_id", "eval_env_id", "final_eval_env_id"):
            value = getattr(self, key)
            if value.removeprefix("eurobot_gym:") not in ENV_IDS:
                raise ConfigError(key, f"must be one of the eurobot-gym envs {sorted(ENV_IDS)} (got {value!r})")
