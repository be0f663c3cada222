"""What every policy offers the evaluator and the deployment: reset on a new scene, act on an observation."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from envs.picking import DragonFruitPickEnv


@runtime_checkable
class Policy(Protocol):
    """A picking policy. `reset` sees the environment after its reset, so that a baseline can read
    what the robot itself knows (the camera's target, the branches it sees); `act` maps an
    observation to an action in [-1, 1]^6."""

    name: str

    def reset(self, env: DragonFruitPickEnv) -> None: ...

    def act(self, obs: np.ndarray) -> np.ndarray: ...

    def stats(self) -> dict[str, Any]:
        """Per-episode facts for the report (planning time, why it gave up, ...)."""
        ...


def toward(target: np.ndarray, q_cmd: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Action that moves the joint target straight toward `target` at the largest allowed step,
    every joint in proportion (a straight line in joint space)."""
    delta = np.asarray(target, float) - q_cmd
    scale = np.max(np.abs(delta) / step)
    return delta / step / max(scale, 1.0)
