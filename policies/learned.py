"""Trained policies as pickle-free files: MLP weights and observation normalization in one .npz
(with a JSON header), run with numpy alone. Nothing here unpickles, so a policy file cannot run code."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from envs import ENV_IDS
from envs.observation import obs_layout
from policies.base import RobotView

FORMAT = "dragonpick-policy/1"
ACTIVATIONS = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0)}


class PolicyFileError(ValueError):
    """A policy file that is missing pieces, has the wrong shapes, or is not a policy file at all."""


def save_policy(
    path: str | Path, layers: list[tuple[np.ndarray, np.ndarray]], obs_mean, obs_var, meta: dict[str, Any]
) -> Path:
    """Write weights [(W (out, in), b (out,)), ...], the normalization and a JSON header to `path`."""
    meta = {"format": FORMAT, **meta}
    arrays = {
        "meta": np.array(json.dumps(meta)),
        "obs_mean": np.asarray(obs_mean, np.float64),
        "obs_var": np.asarray(obs_var, np.float64),
    }
    for i, (W, b) in enumerate(layers):
        arrays[f"W{i}"] = np.asarray(W, np.float32)
        arrays[f"b{i}"] = np.asarray(b, np.float32)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        np.savez_compressed(f, **arrays)
    return path


class MLP:
    """Deterministic actor: normalize, hidden layers with the activation, linear output."""

    def __init__(self, layers, obs_mean, obs_var, clip_obs: float, epsilon: float, activation: str):
        self.layers, self.mean, self.std = layers, obs_mean, np.sqrt(obs_var + epsilon)
        self.clip_obs, self.act_fn = clip_obs, ACTIVATIONS[activation]

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The raw network output for one observation (normalized and clipped first); not clipped to
        the action range."""
        x = np.clip((np.asarray(obs, np.float64) - self.mean) / self.std, -self.clip_obs, self.clip_obs)
        for i, (W, b) in enumerate(self.layers):
            x = W @ x + b
            if i < len(self.layers) - 1:
                x = self.act_fn(x)
        return x


def _read(path: Path) -> tuple[dict[str, Any], MLP]:
    if not path.exists():
        raise FileNotFoundError(f"policy file {path} does not exist")
    if not zipfile.is_zipfile(path):
        raise PolicyFileError(f"{path}: not a .npz policy file (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as z:
            files = dict(z)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise PolicyFileError(f"{path}: not a readable .npz policy file ({e})") from None
    if "meta" not in files:
        raise PolicyFileError(f"{path}: no 'meta' header; not a dragonpick policy file")
    try:
        meta = json.loads(str(files["meta"]))
    except json.JSONDecodeError as e:
        raise PolicyFileError(f"{path}: corrupt 'meta' header ({e})") from None
    if meta.get("format") != FORMAT:
        raise PolicyFileError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    n = int(meta.get("n_layers", 0))
    try:
        layers = [(files[f"W{i}"].astype(np.float64), files[f"b{i}"].astype(np.float64)) for i in range(n)]
        mean, var = files["obs_mean"], files["obs_var"]
    except KeyError as e:
        raise PolicyFileError(f"{path}: missing array {e}") from None
    dim = int(meta["obs_dim"])
    if n == 0 or layers[0][0].shape[1] != dim or mean.shape != (dim,) or var.shape != (dim,):
        raise PolicyFileError(f"{path}: layer shapes do not match obs_dim {dim}")
    for (W, b), (W2, _) in zip(layers, layers[1:]):
        if W.shape[0] != b.shape[0] or W2.shape[1] != W.shape[0]:
            raise PolicyFileError(f"{path}: layer shapes do not chain ({W.shape} -> {W2.shape})")
    out = meta_int(path, meta, "action_dim") if "action_dim" in meta else 6  # a via policy's K x 7 candidates
    if layers[-1][0].shape[0] != out:
        raise PolicyFileError(f"{path}: output size {layers[-1][0].shape[0]}, expected {out} (the header's action_dim)")
    if (
        not all(np.all(np.isfinite(a)) for W, b in layers for a in (W, b))
        or not np.all(np.isfinite(mean))
        or np.any(var < 0)
    ):
        raise PolicyFileError(f"{path}: non-finite weights or normalization")
    mlp = MLP(
        layers,
        mean,
        var,
        float(meta.get("clip_obs", 10.0)),
        float(meta.get("epsilon", 1e-8)),
        meta.get("activation", "tanh"),
    )
    return meta, mlp


def meta_int(path: Path, meta: dict[str, Any], key: str) -> int:
    """A positive integer field of the header, PolicyFileError naming it otherwise."""
    v = meta.get(key)
    if not isinstance(v, int) or isinstance(v, bool) or v < 1:
        raise PolicyFileError(f"{path}: header field {key!r} = {v!r}, expected a positive integer")
    return v


def layout_meta(version: str, detection: str = "reset") -> list[list]:
    """The header's record of an observation layout: [name, size] per part (obs_layout)."""
    return [[name, size] for name, size, *_ in obs_layout(version, detection)]


def _env_of(path: Path, meta: dict[str, Any]) -> tuple[str, str, int]:
    """(env id, version, observation length) a policy file was trained on; files from before the
    header recorded them were trained on DragonFruitPick-v0."""
    env_id = meta.get("env_id", ENV_IDS["v0"])
    version = next((v for v, i in ENV_IDS.items() if i == env_id), None)
    if version is None:
        raise PolicyFileError(f"{path}: trained on {env_id!r}, expected one of {list(ENV_IDS.values())}")
    detection = meta.get("detection", "reset")
    if detection not in ("reset", "live") or (detection == "live" and version != "v1"):
        raise PolicyFileError(
            f"{path}: header field 'detection' = {detection!r}, expected 'reset' or (DragonFruitPick-v1 only) 'live'"
        )
    layout = meta.get("obs_layout")
    expected = obs_layout(version, detection)
    if layout is not None and layout != layout_meta(version, detection):
        raise PolicyFileError(
            f"{path}: its observation layout is not {env_id}'s (detection={detection!r}) in this code "
            f"({len(layout)} parts, expected {len(expected)}): retrain it, or use the code it was trained with"
        )
    return env_id, version, sum(size for _, size, *_ in expected)


class LearnedPolicy:
    """A trained policy; `kind` "direct" maps observations to actions, "residual" corrects the
    RRT-Connect follower (policies.residual), "via" proposes K via-points once per episode for the
    planner-free decision (policies.proposals)."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self.meta, self.mlp = _read(self.path)
        self.name = self.meta.get("name", self.path.stem)
        self.kind = self.meta.get("kind", "direct")
        self.env_id, self.env_version, self.obs_dim = _env_of(self.path, self.meta)
        self.composer = None
        self.via = None
        if self.kind == "via":
            from policies.proposals import NetworkProposer, ProposalPolicy

            k = meta_int(self.path, self.meta, "k")
            if 7 * k != self.mlp.layers[-1][0].shape[0]:
                raise PolicyFileError(
                    f"{path}: k = {k} needs {7 * k} outputs, the network has {self.mlp.layers[-1][0].shape[0]}"
                )
            self.via = ProposalPolicy(NetworkProposer(self.mlp, k), k, self.name)
            push = self.meta.get("push", False)
            if not isinstance(push, bool):
                raise PolicyFileError(f"{path}: header field 'push' = {push!r}, expected true or false")
            self.via.push = push  # trained with the push fallback (the living orchard's gentle contact)
            self.plan_move = self.via.plan_move  # the picking cycle's checked moves (eval.episodes)
        elif self.kind == "residual":
            from policies.residual import ResidualComposer, ResidualSpec

            try:
                spec = ResidualSpec.from_meta(self.meta)
            except (KeyError, TypeError, ValueError) as e:
                raise PolicyFileError(f"{path}: bad residual settings in the header ({e})") from None
            self.composer = ResidualComposer(spec)
        elif self.kind != "direct":
            raise PolicyFileError(f"{path}: unknown policy kind {self.kind!r}")

    def set_episode_seed(self, seed: int) -> None:
        """Seed the planner underneath a residual policy, or a via policy's draws for its picking-cycle
        moves (the network itself is deterministic)."""
        if self.composer is not None:
            self.composer.planner.set_episode_seed(seed)
        if self.via is not None:
            self.via.set_episode_seed(seed)

    def reset(self, view: RobotView) -> None:
        """Plan the residual's path for the new detection (a direct policy keeps no state).
        PolicyFileError if `view` is an environment of another version than the policy's."""
        version = getattr(view, "version", None)
        if version is not None and version != self.env_version:
            raise PolicyFileError(
                f"{self.path}: trained on {self.env_id}, not {ENV_IDS.get(version, version)}: "
                f"make the policy's environment (gym.make({self.env_id!r}))"
            )
        if self.composer is not None:
            self.composer.reset(view)
        if self.via is not None:
            self.via.reset(view)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The network's output clipped to [-1, 1] (direct), or its correction composed with the
        planner's step (residual)."""
        if np.shape(obs) != (self.obs_dim,):
            raise PolicyFileError(
                f"{self.path}: an observation of shape {np.shape(obs)}, expected ({self.obs_dim},): "
                f"the policy was trained on {self.env_id}"
            )
        if self.via is not None:
            return self.via.act(obs)
        if self.composer is None:
            return np.clip(self.mlp(obs), -1.0, 1.0)
        return self.composer.compose(self.mlp(self.composer.augment(obs)))

    def stats(self) -> dict[str, Any]:
        """The planner's per-episode facts for a residual policy, the decision's for a via policy; {}
        for a direct one."""
        if self.via is not None:
            return self.via.stats()
        return self.composer.stats() if self.composer is not None else {}


def load_policy(path: str | Path) -> LearnedPolicy:
    """Load a policy file (FileNotFoundError if missing, PolicyFileError if corrupt)."""
    return LearnedPolicy(path)
