"""The paper's pipeline (Sec. 2.3, 5.2.2): IK to the cut pose from the camera's target, then one
straight joint-space move timed by the trapezoid law, with no knowledge of the branches."""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.picking import DragonFruitPickEnv
from envs.robot import kinematics as K
from envs.robot import params as P
from policies.base import toward


class ScriptedPolicy:
    """IK once on the first detection, then straight to that joint goal."""

    name = "scripted"

    def __init__(self) -> None:
        self.goal: np.ndarray | None = None
        self.unreachable = False
        self.env: DragonFruitPickEnv | None = None

    def reset(self, env: DragonFruitPickEnv) -> None:
        self.env = env
        cam = env._cam
        res = K.solve_ik(cam.point, approach=cam.approach, roll=self._roll(cam))
        self.unreachable = not res.reachable
        if self.unreachable:
            self.goal = None
        else:  # the solution the trapezoid reaches soonest
            t = np.max(np.abs(res.solutions - env.q_cmd) / P.V_MAX, axis=1)
            self.goal = res.solutions[int(np.argmin(t))]

    @staticmethod
    def _roll(cam) -> float:
        """Roll about the approach axis that lines the claws up with the seen stem direction."""
        R0 = K.tool_rotation(cam.approach, 0.0)
        psi = np.arctan2(cam.roll_ref @ R0[:, 1], cam.roll_ref @ R0[:, 0])
        return float((psi + np.pi / 4) % (np.pi / 2) - np.pi / 4)

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self.goal is None:
            return np.zeros(6)
        return toward(self.goal, self.env.q_cmd, self.env._step_size)

    def stats(self) -> dict[str, Any]:
        return {"unreachable": self.unreachable}
