"""PPO training on CPU (stable-baselines3): `python -m training --config training/configs/ppo.yaml`.

Writes to the run directory: TensorBoard logs, checkpoints (resumable), the learning curve, and at
the end a pickle-free policy file with its model card. Ctrl-C (SIGINT) or SIGTERM saves a checkpoint
first; a run started in the background, where the shell ignores SIGINT, takes both too.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import shutil
import signal
import sys
import time
from pathlib import Path

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import configure
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecMonitor, VecNormalize

from training.callbacks import BucketEvalCallback, CheckpointCallback, CurriculumCallback, ProgressCallback
from training.config import TrainConfig
from training.export import export_ppo
from training.sb3_vec import INFO_KEYS, BatchedVecEnv
from training.wrappers import make_env


def _env_fn(cfg: TrainConfig, rank: int, monitor: bool = True):
    def f():
        torch.set_num_threads(1)
        spec = cfg.residual_spec() if cfg.residual else None
        return make_env(
            cfg.env_config(),
            spec,
            seed=cfg.seed * 1000 + rank,
            monitor=monitor,
            path_shaping=cfg.path_shaping,
            penalty=cfg.residual_penalty,
            version=cfg.env_version,
        )

    return f


def make_vec_env(cfg: TrainConfig) -> VecEnv:
    """The training envs of cfg.vec_env, monitored: the batched env (training.sb3_vec, VecMonitor),
    or a DummyVecEnv / SubprocVecEnv of make_env's; sub-env i is seeded cfg.seed * 1000 + i either way."""
    if cfg.vec_env == "batched":
        vec = BatchedVecEnv(
            cfg.n_envs,
            cfg.env_config(),
            num_threads=cfg.threads,
            workers=int(cfg.workers),
            residual=cfg.residual_spec() if cfg.residual else None,
            seeds=[cfg.seed * 1000 + i for i in range(cfg.n_envs)],
            path_shaping=cfg.path_shaping,
            penalty=cfg.residual_penalty,
            version=cfg.env_version,
        )
        return VecMonitor(vec, info_keywords=INFO_KEYS)
    fns = [_env_fn(cfg, i) for i in range(cfg.n_envs)]
    if cfg.vec_env == "subproc" and cfg.n_envs > 1:
        return SubprocVecEnv(fns, start_method="forkserver")
    return DummyVecEnv(fns)


def build(cfg: TrainConfig, out: Path, resume: bool) -> tuple[PPO, VecNormalize]:
    """The vectorized env, its normalization, and PPO (fresh, or from the latest checkpoint)."""
    vec = make_vec_env(cfg)
    ckpt = out / "checkpoints"
    if resume:
        if not (ckpt / "latest.zip").exists():
            raise ValueError(f"--resume: no checkpoint in {ckpt}")
        vec = VecNormalize.load(str(ckpt / "vecnormalize.pkl"), vec)
        model = PPO.load(ckpt / "latest.zip", env=vec, device="cpu")
        return model, vec
    vec = VecNormalize(vec, norm_obs=True, norm_reward=False, clip_obs=10.0)
    return make_ppo(cfg, vec, str(out / "tb")), vec


def make_ppo(cfg: TrainConfig, vec: VecEnv, tensorboard_log: str | None = None) -> PPO:
    """A fresh SB3 PPO on `vec` (normalized already) with the config's hyperparameters, on the CPU."""
    p = cfg.ppo
    return PPO(
        "MlpPolicy",
        vec,
        n_steps=p.n_steps,
        batch_size=p.batch_size,
        n_epochs=p.n_epochs,
        learning_rate=p.learning_rate,
        gamma=p.gamma,
        gae_lambda=p.gae_lambda,
        clip_range=p.clip_range,
        ent_coef=p.ent_coef,
        policy_kwargs={"net_arch": list(p.net_arch), "log_std_init": p.log_std_init},
        tensorboard_log=tensorboard_log,
        seed=cfg.seed,
        device="cpu",
        verbose=0,
    )


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def _stop_signals_interrupt():
    """SIGINT and SIGTERM raise KeyboardInterrupt while training (then the previous handlers)."""
    old = {s: signal.signal(s, _raise_interrupt) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def machine() -> str:
    """CPU, core count and torch version, for the run summary (the wall times depend on them)."""
    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch {torch.__version__}"


def whole_rollouts(total: int, start: int, rollout: int) -> int:
    """The step count PPO reaches when asked for `total` from `start`: whole rollouts of `rollout` steps."""
    if total <= start:
        return total
    return start + math.ceil((total - start) / rollout) * rollout


def train(
    cfg: TrainConfig, out: Path, resume: bool = False, total_steps: int | None = None, config_file: str | None = None
) -> dict:
    """Run (or continue) training to `total_steps`; returns the run summary that is also written
    (`config_file` is where the config came from, for the model card)."""
    out.mkdir(parents=True, exist_ok=True)
    set_random_seed(cfg.seed)
    torch.set_num_threads(1)
    requested = int(total_steps or cfg.total_steps)
    model, vec = build(cfg, out, resume)
    start_steps = model.num_timesteps
    rollout = cfg.ppo.n_steps * cfg.n_envs
    total = whole_rollouts(requested, start_steps, rollout)
    if total != requested:
        print(f"total_steps {requested}: PPO collects whole rollouts of n_steps {cfg.ppo.n_steps} x {cfg.n_envs} envs "
              f"= {rollout} steps, so it trains to {total}", file=sys.stderr)  # fmt: skip
    ckpt = CheckpointCallback(out, cfg.checkpoint_every)
    summary_path = out / "summary.json"
    prev = json.loads(summary_path.read_text()) if resume and summary_path.exists() else {}
    # the learning curve's wall time goes on from the run's earlier parts
    evalcb = BucketEvalCallback(
        _env_fn(cfg, 999, monitor=False),
        cfg.eval_every,
        cfg.eval_episodes,
        out / "learning_curve.csv",
        verbose=1,
        wall_offset=float(prev.get("wall_s", 0.0)),
    )
    callbacks = [ckpt, evalcb, ProgressCallback(total)]
    if total <= model.num_timesteps:  # a resumed run already at its total: export it without learning
        model.set_logger(configure(str(out / "tb"), []))
        for cb in (ckpt, evalcb):  # they save and evaluate after learn() too
            cb.init_callback(model)
            cb.num_timesteps = model.num_timesteps
    if cfg.curriculum.enabled:
        callbacks.insert(0, CurriculumCallback(cfg.curriculum, verbose=1))
    t0 = time.perf_counter()
    interrupted = False
    try:
        with _stop_signals_interrupt():
            if total > model.num_timesteps:
                model.learn(
                    total - model.num_timesteps, callback=callbacks, reset_num_timesteps=not resume, tb_log_name="ppo"
                )
    except KeyboardInterrupt:
        interrupted = True
        print("\ninterrupted: saving a checkpoint", file=sys.stderr)
    wall = time.perf_counter() - t0 + float(prev.get("wall_s", 0.0))
    ckpt.save()
    final = evalcb.evaluate() if cfg.eval_episodes and not interrupted else {}
    meta = {
        "name": cfg.name,
        "kind": "residual" if cfg.residual else "direct",
        "env_version": cfg.env_version,
        **(cfg.residual_spec().to_meta() if cfg.residual else {}),
        "steps": int(model.num_timesteps),
        "seed": cfg.seed,
    }
    policy_path = export_ppo(model, vec, out / "policy.npz", meta)
    summary = {
        **meta,
        "started_at_steps": int(start_steps),
        "wall_s": round(wall, 1),
        "machine": machine(),
        "interrupted": interrupted,
        "final_eval": final,
        "learning_curve": str(out / "learning_curve.csv"),
        "policy": str(policy_path),
        "config": _cfg_dict(cfg),
        "config_file": config_file or prev.get("config_file"),
    }
    summary_path.write_text(json.dumps(summary, indent=2))
    vec.close()
    return summary


def _cfg_dict(cfg: TrainConfig) -> dict:
    import dataclasses

    return dataclasses.asdict(cfg)


#: What a run writes into its directory; one of them there means a run is (or was) there.
RUN_FILES = ("checkpoints", "policy.npz", "summary.json", "learning_curve.csv", "tb")


def main(argv: list[str] | None = None) -> int:
    """`python -m training`: train from a YAML config; 2 on a bad config or nothing to --resume, 130
    when interrupted (after a checkpoint)."""
    ap = argparse.ArgumentParser(prog="python -m training", description=__doc__.splitlines()[0])
    ap.add_argument("--config", required=True, help="YAML training config (see training/configs/ppo.yaml)")
    ap.add_argument("--out", help="run directory (default runs/<name>)")
    ap.add_argument("--resume", action="store_true", help="continue from the run directory's latest checkpoint")
    ap.add_argument(
        "--force", action="store_true", help="start over in a run directory that already holds a run (deletes it)"
    )
    ap.add_argument("--total-steps", type=int, help="override total_steps")
    args = ap.parse_args(argv)
    try:
        cfg = TrainConfig.from_yaml(args.config)
        if args.total_steps is not None and args.total_steps < 1:
            raise ValueError(f"--total-steps {args.total_steps}, expected >= 1")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(args.out or f"runs/{cfg.name}")
    held = sorted(n for n in RUN_FILES if (out / n).exists())
    if held and not args.resume:
        if not args.force:
            print(f"error: {out} already holds a run ({', '.join(held)}): --resume continues it, "
                  "--force deletes it and starts over", file=sys.stderr)  # fmt: skip
            return 2
        print(f"--force: deleting the run in {out} ({', '.join(held)})", file=sys.stderr)
        shutil.rmtree(out)
    try:
        summary = train(cfg, out, resume=args.resume, total_steps=args.total_steps, config_file=args.config)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({k: summary[k] for k in ("name", "steps", "wall_s", "final_eval", "policy")}, indent=2))
    return 130 if summary["interrupted"] else 0
