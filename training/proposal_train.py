"""Train the via-point proposal network (`python -m training.proposal_train --config FILE --out DIR`,
`make train-proposal`): random-shooting demonstrations (training.proposal_labels), a set-covering
regression of the SB3 policy's own network onto them, then SB3 PPO on the one-step proposal decision
(training.proposal_env) as the final optimizer. Writes DIR/policy.npz (a `via` policy file that runs
with numpy alone, policies.learned), the learning curve per occlusion bucket (real v1 episodes of the
policy as it is at each point), the PPO rollouts' clear rate, and summary.json."""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
import yaml
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecNormalize

from envs.config import PickConfig, dataclass_from_dict, world_fields
from envs.picking import ENV_CLASSES
from envs.scene.occlusion import BUCKETS
from policies.proposals import NetworkProposer, ProposalPolicy
from training.config import PPOConfig
from training.export import export_ppo
from training.proposal_env import ProposalEnv
from training.proposal_labels import LabelSettings, collect

#: Env seeds: demonstrations, PPO's scenes and the curve's episodes draw from ranges 2^30 wide above
#: these bases, which overlap: a scene may rarely appear twice (about one shared seed per run, harmless
#: for training). None meets the evaluation's (eval.episodes: seed * 100003 + i, small report seeds).
LABEL_SEED_BASE = 10_000_000
PPO_SEED_BASE = 20_000_000
CURVE_SEED_BASE = 30_000_000


#: The shipped recipe (make train-proposal); named in errors.
DEFAULT_CONFIG = "training/configs/proposal_ppo8.yaml"
#: What a finished or interrupted run leaves in its directory.
RUN_FILES = ("config.yaml", "labels.npz", "policy_pretrain.npz", "learning_curve.csv", "policy.npz", "summary.json")


@dataclass
class ProposalConfig:
    """The whole recipe; every random choice flows from `seed`."""

    name: str = "proposal_ppo8"
    k: int = 8
    seed: int = 0
    #: the orchard trained in: a preset or a YAML file of PickConfig fields (envs.config.world_fields);
    #: None: DragonFruitPick-v1's defaults. The labels' and PPO's scenes are drawn at labels.mix in it.
    world: str | None = None
    #: where no candidate keeps clear, drive straight to the goal (policies.proposals.ProposalPolicy.push):
    #: the analytic base under the network, for worlds whose gentle contact lets it push a cladode aside
    push: bool = False
    workers: int = 2
    label_seeds: int = 12000  # env seeds tried for demonstrations (the blocked ones are labelled)
    labels: LabelSettings = field(default_factory=LabelSettings)
    pretrain_epochs: int = 40
    pretrain_lr: float = 1e-3
    pretrain_batch: int = 256
    #: keep the epoch of least held-out loss rather than the last (the regression overfits its labels)
    pretrain_best: bool = False
    pretrain_weight_decay: float = 0.0  # AdamW's decoupled weight decay; 0: Adam, as before
    precision_weight: float = 0.1  # pulls every output toward its nearest label (set loss, see _set_loss)
    ppo_steps: int = 60000  # one-step decisions
    time_weight: float = 1.0
    curve_every: int = 20000
    curve_episodes: int = 30  # per bucket
    ppo: PPOConfig = field(default_factory=PPOConfig)

    @classmethod
    def load(cls, path: str | Path) -> "ProposalConfig":
        """From YAML; ValueError naming an unknown or bad field."""
        raw = yaml.safe_load(Path(path).read_text())
        if raw is None or raw == {}:  # no text, only comments, or `{}`: not a full default run
            raise ValueError(f"{path} is empty: a proposal config names at least its run (see {DEFAULT_CONFIG})")
        if not isinstance(raw, dict):
            raise ValueError(f"{path}: expected a mapping of settings, got {type(raw).__name__}")
        cfg = dataclass_from_dict(cls, raw, {"labels": LabelSettings, "ppo": PPOConfig}, "proposal config")
        cfg.ppo.validate()
        ints = ("k", "label_seeds", "pretrain_epochs", "pretrain_batch", "ppo_steps", "curve_every", "curve_episodes")
        for name in (*ints, "workers"):
            v = getattr(cfg, name)
            if (
                not isinstance(v, int)
                or isinstance(v, bool)
                or v < (0 if name in ("ppo_steps", "pretrain_epochs") else 1)
            ):
                raise ValueError(f"proposal config field {name!r} = {v!r}, expected a positive integer")
        for name in ("pretrain_lr", "pretrain_weight_decay", "precision_weight", "time_weight"):
            v = getattr(cfg, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not 0 <= v < 1e3:
                raise ValueError(f"proposal config field {name!r} = {v!r}, expected a number >= 0")
        cfg.labels.validate()
        for name in ("push", "pretrain_best"):
            if not isinstance(getattr(cfg, name), bool):
                raise ValueError(f"proposal config field {name!r} = {getattr(cfg, name)!r}, expected true or false")
        if cfg.world is not None:
            if not isinstance(cfg.world, str):
                raise ValueError(
                    f"proposal config field 'world' = {cfg.world!r}, expected a preset name or a YAML path"
                )
            cfg.pick_config()  # ValueError naming the world
        return cfg

    def world_fields(self) -> dict:
        """The PickConfig fields of the world trained in ({} for v1's defaults)."""
        return {} if self.world is None else world_fields(self.world)

    def pick_config(self) -> PickConfig:
        """The world's PickConfig (at its own mix); ValueError naming the world if it is not one."""
        try:
            return PickConfig.with_fields(self.world_fields(), {})
        except (ValueError, TypeError) as e:
            raise ValueError(f"proposal config field 'world' = {self.world!r}: {e}") from None


def _set_loss(pred: torch.Tensor, labels: torch.Tensor, mask: torch.Tensor, w: float) -> torch.Tensor:
    """Each label to its nearest output (coverage: some output proposes every good via-point), plus
    w x each output to its nearest label (precision). pred (B, K, 7), labels (B, L, 7), mask (B, L)."""
    d = ((pred[:, None, :, :] - labels[:, :, None, :]) ** 2).sum(-1)  # (B, L, K)
    cover = (d.min(-1).values * mask).sum() / mask.sum()
    far = torch.where(mask[:, :, None], d, torch.full_like(d, 1e9))
    return cover + w * far.min(1).values.mean()


def _actor(model: PPO, x: torch.Tensor) -> torch.Tensor:
    """The policy's deterministic action (its mean), before clipping."""
    p = model.policy
    return p.action_net(p.mlp_extractor.forward_actor(p.extract_features(x, p.pi_features_extractor)))


def pretrain(model: PPO, vecnorm: VecNormalize, data: dict, cfg: ProposalConfig, log: list) -> None:
    """Regress the actor onto the demonstrations with the set loss (a loop of our own; 10 % held out).
    With cfg.pretrain_best the actor ends with the weights of its least held-out loss."""
    torch.manual_seed(cfg.seed)
    obs = torch.as_tensor(vecnorm.normalize_obs(data["obs"]), dtype=torch.float32)
    labels, mask = torch.as_tensor(data["labels"]), torch.as_tensor(data["mask"])
    n = len(obs)
    perm = torch.randperm(n)
    n_val = max(1, n // 10)
    val, tr = perm[:n_val], perm[n_val:]
    params = list(model.policy.mlp_extractor.policy_net.parameters()) + list(model.policy.action_net.parameters())
    if cfg.pretrain_weight_decay:
        opt = torch.optim.AdamW(params, lr=cfg.pretrain_lr, weight_decay=cfg.pretrain_weight_decay)
    else:
        opt = torch.optim.Adam(params, lr=cfg.pretrain_lr)
    k = cfg.k
    best, best_params = float("inf"), None
    for epoch in range(cfg.pretrain_epochs):
        order = tr[torch.randperm(len(tr))]
        total = 0.0
        for i in range(0, len(order), cfg.pretrain_batch):
            b = order[i : i + cfg.pretrain_batch]
            loss = _set_loss(_actor(model, obs[b]).view(-1, k, 7), labels[b], mask[b], cfg.precision_weight)
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(b)
        with torch.no_grad():
            v = float(_set_loss(_actor(model, obs[val]).view(-1, k, 7), labels[val], mask[val], cfg.precision_weight))
        log.append({"epoch": epoch + 1, "train_loss": total / len(tr), "val_loss": v})
        if cfg.pretrain_best and v < best:
            best, best_params = v, [q.detach().clone() for q in params]
    if best_params is not None:
        with torch.no_grad():
            for q, b in zip(params, best_params):
                q.copy_(b)


def kept_epoch(log: list[dict], best: bool) -> dict | None:
    """The regression's epoch whose weights the actor keeps: the least held-out loss, or the last."""
    if not log:
        return None
    return min(log, key=lambda r: r["val_loss"]) if best else log[-1]


class _TorchNet:
    """The current SB3 actor as proposer network: raw obs -> K x 7 (normalized as in training)."""

    def __init__(self, model: PPO, vecnorm: VecNormalize):
        self.model, self.vecnorm = model, vecnorm

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = torch.as_tensor(self.vecnorm.normalize_obs(np.asarray(obs, np.float32))[None], dtype=torch.float32)
        with torch.no_grad():
            return _actor(self.model, x)[0].numpy()


def world_buckets(config: PickConfig) -> tuple[str, ...]:
    """The scene buckets a world's learning curve measures: none, partial, heavy, and enclosed where its mix has it."""
    return BUCKETS + (("enclosed",) if config.mix_weights.get("enclosed", 0) > 0 else ())


def curve_row(
    policy: ProposalPolicy, env, episodes: int, seed: int = CURVE_SEED_BASE, buckets: tuple[str, ...] = BUCKETS
) -> dict[str, float]:
    """Success per occlusion bucket of `policy` over `episodes` v1 episodes each (fixed seeds)."""
    row, total = {}, []
    for b, bucket in enumerate(buckets):
        wins = []
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + 1000 * b + i, options={"bucket": bucket})
            policy.reset(env)
            done = False
            while not done:
                obs, _, term, trunc, info = env.step(policy.act(obs))
                done = term or trunc
            wins.append(bool(info["is_success"]))
        row[f"success_{bucket}"] = float(np.mean(wins))
        total += wins
    row["success_all"] = float(np.mean(total))
    return row


class CurveWriter:
    """The learning curve CSV (training.report's format: steps, wall_s, success per bucket)."""

    def __init__(self, path: Path, cfg: ProposalConfig, t0: float):
        self.path, self.cfg, self.t0 = path, cfg, t0
        config = cfg.pick_config()
        self.env = ENV_CLASSES["v1"](config)
        self.buckets = world_buckets(config)
        self.rows: list[dict] = []

    def add(self, steps: int, model: PPO, vecnorm: VecNormalize) -> dict:
        """Evaluate the current network as the policy, append the row, rewrite the CSV."""
        policy = ProposalPolicy(NetworkProposer(_TorchNet(model, vecnorm), self.cfg.k), self.cfg.k, self.cfg.name)
        policy.push = self.cfg.push
        row = {"steps": int(steps), "wall_s": round(time.perf_counter() - self.t0, 1)}
        row.update(curve_row(policy, self.env, self.cfg.curve_episodes, buckets=self.buckets))
        self.rows.append(row)
        with open(self.path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            w.writeheader()
            w.writerows(self.rows)
        print("curve @", row["steps"], ", ".join(f"{k}={v:.2f}" for k, v in row.items() if k.startswith("success")))
        return row


class _PPOLog(BaseCallback):
    """Per rollout: the share of decisions with a clear candidate and their mean predicted time; the
    curve every cfg.curve_every decisions."""

    def __init__(self, curve: CurveWriter, vecnorm: VecNormalize, offset: int, every: int, log: list):
        super().__init__()
        self.curve, self.vecnorm, self.offset, self.every, self.log = curve, vecnorm, offset, every, log
        self.clear: list[bool] = []
        self.times: list[float] = []
        self.next = every

    def _on_step(self) -> bool:
        for info in self.locals["infos"]:
            self.clear.append(bool(info["clear"]))
            if info["clear"]:
                self.times.append(float(info["predicted_time"]))
        if self.num_timesteps >= self.next:
            self.next += self.every
            self.curve.add(self.offset + self.num_timesteps, self.model, self.vecnorm)
        return True

    def _on_rollout_end(self) -> None:
        self.log.append(
            {
                "decisions": int(self.num_timesteps),
                "clear_rate": float(np.mean(self.clear)) if self.clear else float("nan"),
                "mean_predicted_time": float(np.mean(self.times)) if self.times else float("nan"),
            }
        )
        self.clear, self.times = [], []


def _vec_env(cfg: ProposalConfig):
    world = cfg.world_fields()

    def make(i: int):
        return lambda: ProposalEnv(cfg.k, cfg.labels.mix, PPO_SEED_BASE + 1_000_000_000 * i, cfg.time_weight, world)

    fns = [make(i) for i in range(cfg.workers)]
    return SubprocVecEnv(fns, start_method="spawn") if cfg.workers > 1 else DummyVecEnv(fns)


def train(cfg: ProposalConfig, out: Path, progress: bool = True) -> dict:
    """The recipe (module doc); returns the summary written to out/summary.json."""
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(asdict(cfg), sort_keys=False))
    t0 = time.perf_counter()
    rng = np.random.default_rng(cfg.seed)
    seeds = [int(s) for s in LABEL_SEED_BASE + rng.choice(1 << 30, cfg.label_seeds, replace=False)]
    data = collect(seeds, cfg.labels, cfg.workers, progress, cfg.world_fields())
    t_labels = time.perf_counter() - t0
    if len(data["obs"]) < 2:
        raise ValueError(
            f"{len(data['obs'])} of {len(seeds)} scenes got a demonstration: raise label_seeds or labels.uniform, "
            f"or use a mix with blocked scenes (labels.mix = {cfg.labels.mix!r})"
        )
    np.savez_compressed(out / "labels.npz", **data)
    print(
        f"labels: {len(data['obs'])} scenes labelled of {int(data['blocked'])} blocked, "
        f"{len(seeds)} tried, {t_labels:.0f} s"
    )

    venv = _vec_env(cfg)
    vecnorm = VecNormalize(venv, norm_obs=True, norm_reward=False, clip_obs=10.0, gamma=cfg.ppo.gamma)
    vecnorm.obs_rms.mean = data["obs"].mean(0).astype(np.float64)
    vecnorm.obs_rms.var = data["obs"].var(0).astype(np.float64)
    vecnorm.training = False  # the demonstrations' statistics, fixed: the exported file carries them
    p = cfg.ppo
    model = PPO(
        "MlpPolicy", vecnorm, n_steps=p.n_steps, batch_size=p.batch_size, n_epochs=p.n_epochs,
        learning_rate=p.learning_rate, gamma=p.gamma, gae_lambda=p.gae_lambda, clip_range=p.clip_range,
        ent_coef=p.ent_coef, seed=cfg.seed, device="cpu", verbose=0,
        policy_kwargs={"net_arch": list(p.net_arch), "log_std_init": p.log_std_init},
    )  # fmt: skip
    pre_log: list = []
    pretrain(model, vecnorm, data, cfg, pre_log)
    t_pre = time.perf_counter() - t0 - t_labels
    kept = kept_epoch(pre_log, cfg.pretrain_best)
    print(
        f"pretrain: val loss {kept['val_loss']:.4f} at epoch {kept['epoch']} of {cfg.pretrain_epochs}, {t_pre:.0f} s"
        if kept
        else "pretrain: none"
    )

    world = cfg.pick_config()
    meta = {"kind": "via", "k": cfg.k, "env_version": "v1", "action_dim": 7 * cfg.k}
    if cfg.world is not None:  # the files of v1's default world keep their header as before
        meta.update(world=cfg.world, detection=world.detection)
    if cfg.push:
        meta["push"] = True
    # the demonstrations alone, before PPO: the ablation that measures PPO's share
    export_ppo(model, vecnorm, out / "policy_pretrain.npz", {"name": f"{cfg.name}_pretrain", **meta})
    curve = CurveWriter(out / "learning_curve.csv", cfg, t0)
    curve.add(0, model, vecnorm)  # the demonstrations alone: PPO's share is what the curve gains after this
    ppo_log: list = []
    if cfg.ppo_steps:
        model.learn(cfg.ppo_steps, callback=_PPOLog(curve, vecnorm, 0, cfg.curve_every, ppo_log), progress_bar=False)
        if not curve.rows or curve.rows[-1]["steps"] != model.num_timesteps:
            curve.add(model.num_timesteps, model, vecnorm)
    venv.close()
    export_ppo(model, vecnorm, out / "policy.npz", {"name": cfg.name, **meta})
    summary = {
        "name": cfg.name,
        "k": cfg.k,
        "wall_s": round(time.perf_counter() - t0, 1),
        "labels_s": round(t_labels, 1),
        "pretrain_s": round(t_pre, 1),
        "seeds_tried": int(data["tried"]),
        "scenes_blocked": int(data["blocked"]),
        "scenes_labelled": len(data["obs"]),
        "ppo_decisions": int(model.num_timesteps),
        "pretrain": pre_log,
        "pretrain_kept": kept,  # the epoch whose weights the regression kept (kept_epoch), None without one
        "ppo": ppo_log,
        "curve": curve.rows,
    }
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


def main(argv: list[str] | None = None) -> int:
    """The command line: exit 0, or 2 with the config's error."""
    ap = argparse.ArgumentParser(prog="python -m training.proposal_train", description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", required=True, help=f"YAML recipe ({DEFAULT_CONFIG})")
    ap.add_argument("--out", required=True, help="run directory (policy.npz, learning_curve.csv, summary.json)")
    ap.add_argument(
        "--force", action="store_true", help="start over in a directory that holds a run (deletes its files)"
    )
    ap.add_argument("--no-progress", action="store_true")
    a = ap.parse_args(argv)
    try:
        cfg = ProposalConfig.load(a.config)
    except (OSError, ValueError, TypeError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = Path(a.out)
    held = [n for n in RUN_FILES if (out / n).exists()]
    if held:
        if not a.force:
            print(
                f"error: {out} already holds a run ({', '.join(held)}): --force deletes it and starts over",
                file=sys.stderr,
            )
            return 2
        print(f"--force: deleting the run in {out} ({', '.join(held)})", file=sys.stderr)
        for n in held:
            (out / n).unlink()
    try:
        s = train(cfg, out, progress=not a.no_progress)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(
        f"wrote {a.out}/policy.npz: {s['scenes_labelled']} demonstrations, "
        f"{s['ppo_decisions']} PPO decisions, {s['wall_s']:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
