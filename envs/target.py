"""The cut pose (`Target`: point, approach axis, roll reference, IK joints) and a TCP pose's errors
against it. The success test (envs.task) and the observation (envs.observation) read them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


@dataclass
class Target:
    """A cut pose in the base frame: point, approach axis, roll reference, and the IK joints."""

    point: np.ndarray
    approach: np.ndarray
    roll_ref: np.ndarray
    q: np.ndarray


class PoseErrors(NamedTuple):
    """A TCP pose's errors against a cut pose: position [m], axis [rad], roll [rad, mod 90 deg]."""

    position: float
    axis: float
    roll: float


def pose_errors(g: np.ndarray, target: Target) -> PoseErrors:
    """(position [m], axis [rad], roll [rad, mod 90 deg]) errors of TCP pose g against the target."""
    pos = float(np.linalg.norm(g[:3, 3] - target.point))
    axis = float(np.arccos(np.clip(g[:3, 2] @ target.approach, -1.0, 1.0)))
    roll = abs(roll_error_signed(g, target.roll_ref))
    return PoseErrors(pos, axis, roll)


def roll_error_signed(g: np.ndarray, roll_ref: np.ndarray) -> float:
    """Signed roll [rad] of the claws about the tool axis from the roll reference, in [-45, 45) deg."""
    psi = np.arctan2(roll_ref @ g[:3, 1], roll_ref @ g[:3, 0])
    return float((psi + np.pi / 4) % (np.pi / 2) - np.pi / 4)


def nearest_claw_turn(q_goal: np.ndarray, q: np.ndarray, lower: float, upper: float) -> np.ndarray:
    """q_goal with J6 turned by a multiple of 90 deg to the equivalent nearest q's J6 within
    [lower, upper]: the four claws make those four J6 angles the same cut pose (the roll test is
    modulo 90 deg), and the nearest is the one to steer to."""
    out = np.array(q_goal, dtype=float)
    k = np.arange(-4, 5)
    cand = out[5] + k * (np.pi / 2)
    cand = cand[(cand >= lower) & (cand <= upper)]
    if len(cand):
        out[5] = cand[np.argmin(np.abs(cand - q[5]))]
    return out
