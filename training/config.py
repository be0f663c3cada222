"""Validated training configuration (YAML): PPO settings, environment, residual, curriculum, eval."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from envs.config import PickConfig, dataclass_from_dict
from policies.planner import CORNER_RULES, MAX_PLANS
from policies.residual import ResidualSpec

#: The vector envs training can run on (TrainConfig.vec_env).
VEC_ENVS = ("batched", "dummy", "subproc")


def _num(name: str, v: Any, lo: float, hi: float, integer: bool = False) -> None:
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and lo <= v <= hi
    if integer:
        ok = ok and float(v).is_integer()
    if not ok:
        kind = "an integer" if integer else "a number"
        raise ValueError(f"training config field {name!r} = {v!r}, expected {kind} in [{lo}, {hi}]")


@dataclass
class PPOConfig:
    """stable-baselines3 PPO settings under their names there; net_arch: hidden widths of the policy
    and value networks."""

    n_steps: int = 1024  # env steps per sub-env per rollout (the rollout is n_steps x n_envs)
    batch_size: int = 256  # minibatch size of each gradient step
    n_epochs: int = 5  # passes over each rollout
    learning_rate: float = 3e-4  # Adam's step size
    gamma: float = 0.99  # discount per control step (0.1 s)
    gae_lambda: float = 0.95  # GAE's bias-variance trade-off
    clip_range: float = 0.2  # PPO's ratio clip
    ent_coef: float = 0.0  # entropy bonus weight
    log_std_init: float = -1.0  # initial log std of the Gaussian actions (-1: std 0.37 of the largest step)
    net_arch: list[int] = field(default_factory=lambda: [256, 256])  # hidden widths, policy and value nets

    def validate(self) -> None:
        """ValueError naming the first setting outside its range."""
        _num("ppo.n_steps", self.n_steps, 8, 1 << 16, True)
        _num("ppo.batch_size", self.batch_size, 8, 1 << 16, True)
        _num("ppo.n_epochs", self.n_epochs, 1, 100, True)
        _num("ppo.learning_rate", self.learning_rate, 1e-7, 1e-1)
        _num("ppo.gamma", self.gamma, 0.5, 1.0)
        _num("ppo.gae_lambda", self.gae_lambda, 0.5, 1.0)
        _num("ppo.clip_range", self.clip_range, 0.01, 1.0)
        _num("ppo.ent_coef", self.ent_coef, 0.0, 1.0)
        _num("ppo.log_std_init", self.log_std_init, -5.0, 2.0)
        if not (
            isinstance(self.net_arch, list)
            and self.net_arch
            and all(isinstance(h, int) and 1 <= h <= 4096 for h in self.net_arch)
        ):
            raise ValueError(
                f"training config field 'ppo.net_arch' = {self.net_arch!r}, expected a list of layer sizes in [1, 4096]"
            )


@dataclass
class CurriculumConfig:
    """Obstructed share of the training mix: starts at `start`, rises by `step` whenever the recent
    success rate reaches `threshold`, up to `end`."""

    enabled: bool = True  # false: the env's own mix throughout
    start: float = 0.1  # obstructed share (partial + heavy) at the start
    end: float = 0.5  # largest obstructed share
    step: float = 0.1  # rise of the share per promotion
    threshold: float = 0.8  # recent success rate that promotes
    window: int = 100  # episodes of the recent success rate

    def validate(self) -> None:
        """ValueError for a share outside [0, 1], start above end, or a window outside [1, 100000] episodes."""
        for n in ("start", "end", "step", "threshold"):
            _num(f"curriculum.{n}", getattr(self, n), 0.0, 1.0)
        if self.start > self.end:
            raise ValueError(f"training config: curriculum.start {self.start} is above curriculum.end {self.end}")
        _num("curriculum.window", self.window, 1, 100_000, True)


@dataclass
class TrainConfig:
    """One training run, the fields of a YAML file in training/configs/: steps, seed, vector env, the
    residual's composition, curriculum, evaluation."""

    total_steps: int = 600_000  # env steps of the whole run (rounded up to whole rollouts, said at the start)
    seed: int = 0  # every random choice of the run flows from it (env seeds, network init, PPO's sampling)
    n_envs: int = 2  # sub-environments stepped together
    #: "batched": training.sb3_vec over envs.vector (the physics on `threads` threads, or `workers` processes);
    #: "dummy" / "subproc": SB3's DummyVecEnv / SubprocVecEnv of single envs (eval.benchmarks.vecenv
    #: measures the three). A batched and a dummy run with the same seed train the same policy.
    vec_env: str = "batched"
    #: physics threads of the batched env (null: the machine's cores, at most n_envs)
    threads: int | None = None
    #: chunks of the batched env's sub-envs, each on its own core: the training process and workers - 1
    #: worker processes (1: all in the training process); > 1 needs residual: false (the planner reads
    #: the env objects) and threads null or 1
    workers: int = 1
    #: the env version trained on (envs.ENV_IDS: v0, or v1 with the camera's detections); the policy
    #: file records it. The residual composes over v0's observation only.
    env_version: str = "v0"
    #: the network corrects the RRT-Connect planner's action (policies/residual.py) instead of acting alone
    residual: bool = True
    residual_scale: float = 0.5  # largest correction, in action units
    #: corner rule of the planner under the residual (policies/residual.py): "loose" (passed nearby,
    #: the first policies), "strict" (the baseline's own: a zero correction is then the baseline) or
    #: "checked" (passed nearby where the line to the next waypoint keeps the planner's margin)
    residual_corners: str = "loose"
    #: shield margin [m]: corrections whose joint target comes closer to a seen branch are dropped (0: off)
    residual_shield: float = 0.0
    #: reward penalty per step on the squared norm of the correction (keeps it off where it does not help)
    residual_penalty: float = 0.0
    #: the network also sees the waypoint after the next one
    residual_lookahead: bool = False
    #: on the last piece, this close to the planned goal [rad, m] the planner acts alone (0: off)
    residual_goal_zone: float = 0.0
    #: RRT-Connect attempts per episode under the residual, the fastest path kept
    residual_plans: int = 1
    #: reward progress along the planner's path instead of the straight line (training/wrappers.py)
    path_shaping: bool = False
    eval_every: int = 50_000  # env steps between per-bucket evaluations (eval/success_* in TensorBoard)
    eval_episodes: int = 30  # per bucket
    checkpoint_every: int = 50_000  # env steps between checkpoints (--resume continues from the last)
    name: str = "ppo_residual"  # the run's and the exported policy's name
    ppo: PPOConfig = field(default_factory=PPOConfig)  # SB3 PPO's settings (PPOConfig)
    curriculum: CurriculumConfig = field(default_factory=CurriculumConfig)  # obstructed share over training
    #: the environment's config fields (PickConfig; docs/env.md lists them), on top of its defaults
    env: dict[str, Any] = field(default_factory=dict)

    def validate(self) -> "TrainConfig":
        """Check every field (ValueError naming the first bad one and what it expects); returns self."""
        _num("total_steps", self.total_steps, 1, 1e9, True)
        _num("seed", self.seed, 0, 2**31 - 1, True)
        _num("n_envs", self.n_envs, 1, 64, True)
        if self.vec_env not in VEC_ENVS:
            raise ValueError(f"training config field 'vec_env' = {self.vec_env!r}, expected one of {list(VEC_ENVS)}")
        if self.threads is not None:
            _num("threads", self.threads, 1, 64, True)
        _num("workers", self.workers, 1, 64, True)
        if self.workers > 1:
            why = None
            if self.vec_env != "batched":
                why = f"worker processes are the batched env's (vec_env is {self.vec_env!r})"
            elif self.workers > self.n_envs:
                why = f"expected at most n_envs = {self.n_envs}"
            elif self.residual:
                why = "the residual's planner reads the env objects, which live in the workers: set residual: false"
            elif self.threads not in (None, 1):
                why = f"each worker steps its chunk on 1 thread: set threads to null or 1 (it is {self.threads})"
            if why is not None:
                raise ValueError(f"training config field 'workers' = {self.workers}: {why}")
        if self.env_version not in ("v0", "v1"):
            raise ValueError(f"training config field 'env_version' = {self.env_version!r}, expected v0 or v1")
        if self.env_version != "v0" and self.residual:
            raise ValueError(
                f"training config field 'env_version' = {self.env_version!r} with residual: true: the residual "
                "composes over v0's observation only (set residual: false)"
            )
        if not isinstance(self.residual, bool):
            raise ValueError(f"training config field 'residual' = {self.residual!r}, expected true or false")
        _num("residual_scale", self.residual_scale, 0.01, 2.0)
        if self.residual_corners not in CORNER_RULES:
            raise ValueError(
                f"training config field 'residual_corners' = {self.residual_corners!r}, "
                f"expected one of {sorted(CORNER_RULES)}"
            )
        _num("residual_shield", self.residual_shield, 0.0, 0.1)
        _num("residual_penalty", self.residual_penalty, 0.0, 10.0)
        _num("residual_goal_zone", self.residual_goal_zone, 0.0, 1.0)
        _num("residual_plans", self.residual_plans, 1, MAX_PLANS, True)
        if not isinstance(self.residual_lookahead, bool):
            raise ValueError(
                f"training config field 'residual_lookahead' = {self.residual_lookahead!r}, expected true or false"
            )
        self.residual_spec()  # the composition's own checks (an integer count of plans)
        if not isinstance(self.path_shaping, bool):
            raise ValueError(f"training config field 'path_shaping' = {self.path_shaping!r}, expected true or false")
        _num("eval_every", self.eval_every, 1, 1e9, True)
        _num("eval_episodes", self.eval_episodes, 0, 10_000, True)
        _num("checkpoint_every", self.checkpoint_every, 1, 1e9, True)
        if not isinstance(self.name, str) or not self.name.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"training config field 'name' = {self.name!r}, expected letters, digits, '_' or '-'")
        self.ppo.validate()
        self.curriculum.validate()
        try:
            self.env_config()
        except ValueError as e:
            raise ValueError(f"training config field 'env': {e}") from None
        return self

    def residual_spec(self) -> ResidualSpec:
        """The residual composition the residual_* fields describe."""
        return ResidualSpec.with_corners(
            self.residual_corners,
            self.residual_scale,
            self.residual_shield,
            self.residual_lookahead,
            self.residual_goal_zone,
            self.residual_plans,
        )

    def env_config(self) -> PickConfig:
        """The environment's config: the defaults with the `env` overrides (validated)."""
        return PickConfig.from_dict(self.env)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> "TrainConfig":
        """A validated config from a parsed YAML mapping; ValueError for an unknown field or a bad value."""
        return dataclass_from_dict(
            cls, raw, {"ppo": PPOConfig, "curriculum": CurriculumConfig}, "training config"
        ).validate()

    @classmethod
    def from_yaml(cls, path: str | Path) -> "TrainConfig":
        """Read and validate a YAML config; ValueError if the file is missing, not YAML or not a valid config."""
        path = Path(path)
        if not path.exists():
            raise ValueError(f"training config file {path} does not exist")
        try:
            raw = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            raise ValueError(f"{path}: not valid YAML: {e}") from None
        if raw is None or raw == {}:  # no text, only comments, or `{}`: not a full default run
            raise ValueError(
                f"{path} is empty: a training config names at least its run (see training/configs/ppo.yaml)"
            )
        return cls.from_dict(raw)
