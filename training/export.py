"""Turn a trained SB3 PPO actor and its VecNormalize statistics into a pickle-free policy file."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecNormalize

from envs import ENV_IDS
from policies.learned import layout_meta, save_policy


def actor_layers(model: PPO) -> list[tuple]:
    """(W, b) of the actor's hidden layers and its mean-action head, in order."""
    linears = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    linears.append(model.policy.action_net)
    return [(m.weight.detach().cpu().numpy(), m.bias.detach().cpu().numpy()) for m in linears]


def export_ppo(model: PPO, vecnorm: VecNormalize, path: str | Path, meta: dict[str, Any]) -> Path:
    """Write `path` (.npz) with the deterministic actor and the observation normalization; the header
    records the env it was trained on (meta's `env_version`, default v0) and that env's observation layout
    (with meta's `detection` camera, default "reset")."""
    meta = dict(meta)
    version = meta.pop("env_version", "v0")
    detection = meta.get("detection", "reset")
    acts = {torch.nn.Tanh: "tanh", torch.nn.ReLU: "relu"}
    activation = acts[model.policy.activation_fn]
    layers = actor_layers(model)
    rms = vecnorm.obs_rms
    return save_policy(
        path,
        layers,
        rms.mean,
        rms.var,
        {
            **meta,
            "env_id": ENV_IDS[version],
            "obs_layout": layout_meta(version, detection),
            "n_layers": len(layers),
            "obs_dim": int(layers[0][0].shape[1]),
            "activation": activation,
            "clip_obs": float(vecnorm.clip_obs),
            "epsilon": float(vecnorm.epsilon),
        },
    )
