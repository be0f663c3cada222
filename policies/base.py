"""What every policy offers the evaluator and the deployment: reset on a new scene, act on an observation."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from envs.observation import Target
from envs.robot.kinematics import tool_rotation
from envs.scene.orchard import Layout


class RobotView(Protocol):
    """What the robot itself knows; DragonFruitPickEnv offers it, and so does the deployment adapter."""

    camera_target: Target
    q_cmd: np.ndarray
    step_size: np.ndarray
    control_dt: float
    q: np.ndarray
    qd: np.ndarray
    #: what the arm may touch (PickConfig.contact): "strict" nothing, "gentle" a cladode pushed aside
    contact_rule: str

    def seen_layout(self) -> Layout:
        """The fruit and branches as the camera sees them, what a planner may avoid (not the true scene)."""
        ...


@runtime_checkable
class Policy(Protocol):
    """A picking policy. `reset` gets the robot's view after a new detection, so that a baseline can
    plan with the camera's target and the branches it sees; `act` maps an observation to an action
    in [-1, 1]^6 (the environment's action space)."""

    name: str

    def reset(self, view: RobotView) -> None:
        """Start an episode from the robot's view after a new detection."""
        ...

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The action for an observation: joint-target steps in [-1, 1]^6, the environment's action space."""
        ...

    def stats(self) -> dict[str, Any]:
        """Per-episode facts for the report (planning time, why it gave up, ...)."""
        ...


def seed_episode(policy: Any, seed: int) -> bool:
    """Seed a randomized policy for one episode (its optional `set_episode_seed`); False when the
    policy draws no random numbers."""
    hook = getattr(policy, "set_episode_seed", None)
    if callable(hook):
        hook(seed)
    return callable(hook)


def roll_for(cam: Target) -> float:
    """Roll about the approach axis that lines the claws up with the seen stem direction (mod 90 deg)."""
    R0 = tool_rotation(cam.approach, 0.0)
    psi = np.arctan2(cam.roll_ref @ R0[:, 1], cam.roll_ref @ R0[:, 0])
    return float((psi + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def toward(target: np.ndarray, q_cmd: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Action that moves the joint target straight toward `target` at the largest allowed step,
    every joint in proportion (a straight line in joint space)."""
    delta = np.asarray(target, float) - q_cmd
    scale = np.max(np.abs(delta) / step)
    return delta / step / max(scale, 1.0)


def env_version(policy: Any) -> str:
    """The env version a policy acts in: a learned policy's file records it; the baselines act in v0."""
    return getattr(policy, "env_version", "v0")


def world_env_version(policy: Any, config: Any) -> str:
    """The env version a policy runs in under PickConfig `config`: v1 for a world with living options
    (the baselines act there too), otherwise the policy's own (env_version). Eval and the deployment
    adapter both build that version's observation."""
    return "v1" if config.living else env_version(policy)
