"""The paper's pipeline (Sec. 2.3, 5.2.2): IK to the cut pose from the camera's target, then one
straight joint-space move timed by the trapezoid law, with no knowledge of the branches."""

from __future__ import annotations

from typing import Any

import numpy as np

from envs.robot import kinematics as K
from envs.robot import params as P
from policies.base import RobotView, roll_for, toward


class ScriptedPolicy:
    """IK once on the first detection, then straight to that joint goal."""

    name = "scripted"

    def __init__(self) -> None:
        self.goal: np.ndarray | None = None
        self.unreachable = False
        self.view: RobotView | None = None

    def reset(self, view: RobotView) -> None:
        """IK on the detection; the goal is the solution the trapezoid reaches soonest (none if unreachable)."""
        self.view = view
        cam = view.camera_target
        res = K.solve_ik(cam.point, approach=cam.approach, roll=roll_for(cam))
        self.unreachable = not res.reachable
        if self.unreachable:
            self.goal = None
        else:  # the solution the trapezoid reaches soonest
            t = np.max(np.abs(res.solutions - view.q_cmd) / P.V_MAX, axis=1)
            self.goal = res.solutions[int(np.argmin(t))]

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Step toward the joint goal (zeros when the target is out of reach)."""
        if self.goal is None:
            return np.zeros(6)
        return toward(self.goal, self.view.q_cmd, self.view.step_size)

    def stats(self) -> dict[str, Any]:
        """Whether the camera's target was out of reach."""
        return {"unreachable": self.unreachable}
