"""The host's last check before the wire: six finite numbers, targets inside the deployment's range."""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.robot import params as P

N = P.N_JOINTS


class Gate:
    """The host's last check before the wire: finite actions and targets inside the joint range sent
    in CONFIG (the MCU plans the motion and checks its path, speeds and accelerations itself)."""

    def __init__(self, q_min: np.ndarray, q_max: np.ndarray) -> None:
        self.q_min, self.q_max = q_min, q_max

    @staticmethod
    def finite_action(a: Any) -> np.ndarray | None:
        """The action as a float (6,) array, or None when it is not 6 finite numbers."""
        try:
            arr = np.asarray(a, dtype=float)
        except (TypeError, ValueError):
            return None
        if arr.shape != (N,) or not np.all(np.isfinite(arr)):
            return None
        return arr

    def clamp_target(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q clipped to [q_min, q_max], mask of the joints clipped)."""
        out = np.clip(q, self.q_min, self.q_max)
        return out, out != q
