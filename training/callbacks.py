"""Training callbacks: occlusion curriculum, per-bucket evaluation (learning curve), checkpoints, progress."""

from __future__ import annotations

import csv
import time
from collections import deque
from pathlib import Path

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize
from tqdm import tqdm

from envs.scene.occlusion import BUCKETS


def mix_with_obstructed(p: float) -> dict[str, float]:
    """A bucket mix with share p obstructed, split evenly between partial and heavy."""
    p = float(np.clip(p, 0.0, 1.0))
    return {"none": 1.0 - p, "partial": p / 2, "heavy": p / 2}


class CurriculumCallback(BaseCallback):
    """Raises the obstructed share of the training mix as the recent success rate rises."""

    def __init__(self, cfg, verbose: int = 0):
        super().__init__(verbose)
        self.cfg = cfg
        self.share = cfg.start
        self.recent: deque[bool] = deque(maxlen=cfg.window)

    def _on_training_start(self) -> None:
        self.training_env.env_method("set_mix", mix_with_obstructed(self.share))

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            if "episode" in info:
                self.recent.append(bool(info.get("is_success", False)))
        full = len(self.recent) == self.recent.maxlen
        if full and np.mean(self.recent) >= self.cfg.threshold and self.share < self.cfg.end - 1e-9:
            self.share = min(self.cfg.end, self.share + self.cfg.step)
            self.training_env.env_method("set_mix", mix_with_obstructed(self.share))
            self.recent.clear()
            if self.verbose:
                print(f"curriculum: obstructed share -> {self.share:.2f}")
        self.logger.record("curriculum/obstructed_share", self.share)
        return True


class BucketEvalCallback(BaseCallback):
    """Every `every` steps: deterministic episodes per occlusion bucket on fixed seeds; writes the
    learning curve (steps, wall time, success per bucket) to CSV and TensorBoard."""

    def __init__(
        self,
        make_eval_env,
        every: int,
        episodes: int,
        csv_path: Path,
        seed: int = 10_000,
        verbose: int = 0,
        wall_offset: float = 0.0,
    ):
        """wall_offset [s]: training time before this process (a resumed run), added to the curve's."""
        super().__init__(verbose)
        self.make_eval_env, self.every, self.episodes = make_eval_env, every, episodes
        self.csv_path, self.seed = Path(csv_path), seed
        self.env = None
        self.t0 = time.perf_counter() - wall_offset
        self.last = -1
        self.history: list[dict] = []

    def _on_training_start(self) -> None:
        self.last = self.num_timesteps // self.every

    def evaluate(self) -> dict:
        """One evaluation on the fixed seeds: success per bucket and overall, logged and appended to
        the CSV; the row."""
        if self.env is None:
            self.env = self.make_eval_env()
        vecnorm = self.model.get_vec_normalize_env()
        row = {"steps": int(self.num_timesteps), "wall_s": round(time.perf_counter() - self.t0, 1)}
        total = []
        for b, bucket in enumerate(BUCKETS):
            wins = []
            for i in range(self.episodes):
                obs, _ = self.env.reset(seed=self.seed + 1000 * b + i, options={"bucket": bucket})
                done = False
                while not done:
                    x = vecnorm.normalize_obs(obs) if isinstance(vecnorm, VecNormalize) else obs
                    action, _ = self.model.predict(x, deterministic=True)
                    obs, _, term, trunc, info = self.env.step(action)
                    done = term or trunc
                wins.append(bool(info["is_success"]))
            row[f"success_{bucket}"] = float(np.mean(wins)) if wins else float("nan")
            total += wins
            self.logger.record(f"eval/success_{bucket}", row[f"success_{bucket}"])
        row["success_all"] = float(np.mean(total)) if total else float("nan")
        self.logger.record("eval/success_all", row["success_all"])
        self.history.append(row)
        new = not self.csv_path.exists()
        with open(self.csv_path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(row))
            if new:
                w.writeheader()
            w.writerow(row)
        if self.verbose:
            print(
                f"eval @ {row['steps']}: "
                + ", ".join(f"{k}={v:.2f}" for k, v in row.items() if k.startswith("success"))
            )
        return row

    def _on_step(self) -> bool:
        k = self.num_timesteps // self.every
        if k > self.last and self.episodes > 0:
            self.last = k
            self.evaluate()
        return True


class CheckpointCallback(BaseCallback):
    """Saves model and normalization every `every` steps (and on demand) as checkpoints/latest.*."""

    def __init__(self, out: Path, every: int, verbose: int = 0):
        super().__init__(verbose)
        self.dir = Path(out) / "checkpoints"
        self.every = every
        self.last = -1

    def save(self) -> None:
        """Write checkpoints/latest.zip and the VecNormalize statistics beside it (resuming needs both)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        self.model.save(self.dir / "latest.zip")
        vec = self.model.get_vec_normalize_env()
        if vec is not None:
            vec.save(str(self.dir / "vecnormalize.pkl"))

    def _on_training_start(self) -> None:
        self.last = self.num_timesteps // self.every

    def _on_step(self) -> bool:
        k = self.num_timesteps // self.every
        if k > self.last:
            self.last = k
            self.save()
        return True


class ProgressCallback(BaseCallback):
    """A tqdm bar over environment steps with the recent success rate."""

    def __init__(self, total: int):
        super().__init__()
        self.total = total
        self.recent: deque[bool] = deque(maxlen=100)

    def _on_training_start(self) -> None:
        self.bar = tqdm(total=self.total, initial=self.num_timesteps, unit="step", dynamic_ncols=True, mininterval=2.0)

    def _on_step(self) -> bool:
        for info in self.locals.get("infos", []):
            if "episode" in info:
                self.recent.append(bool(info.get("is_success", False)))
        if self.recent and self.num_timesteps % 2048 == 0:
            self.bar.set_postfix(success=f"{np.mean(self.recent):.2f}", refresh=False)
        self.bar.update(self.num_timesteps - self.bar.n)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()
