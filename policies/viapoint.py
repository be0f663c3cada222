"""A planner-free picking baseline: the straight joint line to the camera's IK goal, or, where the
branches the camera sees block it, the fastest clear path through one of K via-points drawn uniformly
in the joint ranges (issue 15's "uniform random proposals", the reference a learned proposer must
beat with the same K and the same check). No OMPL, no search tree: K candidates, each checked with
the planner's collision test (policies.seen_scene) along start -> via -> goal, cheapest first, so a
decision costs one check where the line is clear and stops at the first clear candidate otherwise.
The path runs corner to corner at rest, each piece a trapezoid of the motion law."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from envs.robot import kinematics as K
from envs.robot import params as P
from envs.robot.trapezoid import plan_batch
from policies.base import RobotView, roll_for, toward
from policies.seen_scene import MARGIN, STRICT_CORNER_SPEED, WAYPOINT_TOL, SeenScene

#: Joint step [rad, m] between the configurations checked along each piece of a candidate path.
CHECK_STEP = 0.02


def _times(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Trapezoid durations [s] of the rest-to-rest pieces a[i] -> b[i] (rows)."""
    return plan_batch(a, b).duration


class ViaPointPolicy:
    """The straight line, or the fastest of `k` uniform via-points whose path keeps `margin` from the
    seen branches (checked every CHECK_STEP); the straight line again if none does."""

    def __init__(self, k: int = 32, seed: int = 0, margin: float = MARGIN):
        if not isinstance(k, int) or k < 1:
            raise ValueError(f"k = {k!r}, expected an integer >= 1 (via-points per decision)")
        self.k, self.margin = k, float(margin)
        self.name = f"via_random{k}"
        self.scene = SeenScene()
        self.set_episode_seed(seed)
        self.path: list[np.ndarray] = []
        self._i = 1
        self._stats: dict[str, Any] = {}
        self.view: RobotView | None = None

    def set_episode_seed(self, seed: int) -> None:
        """The via-points of an episode come from its seed."""
        self._rng = np.random.default_rng(int(seed))

    def reset(self, view: RobotView) -> None:
        """IK to the camera's target (the solution the trapezoid reaches soonest that keeps the margin,
        else any), then the straight line or the fastest clear via-point path."""
        t0 = time.perf_counter()
        self.view, self.path, self._i = view, [], 1
        self.scene.load(view)
        cam = view.camera_target
        res = K.solve_ik(cam.point, approach=cam.approach, roll=roll_for(cam))
        self._stats = {"unreachable": not res.reachable, "straight": False, "via": False, "candidates_checked": 0}
        if res.reachable:
            start = np.asarray(view.q_cmd, float).copy()
            order = np.argsort(np.max(np.abs(res.solutions - start) / P.V_MAX, axis=1))
            vias = self._rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER, (self.k, P.N_JOINTS))
            for margin in (self.margin, 0.0):  # near the fruit its parent branch may be closer than the margin
                goals = [res.solutions[i] for i in order if self.scene.keeps_clear(res.solutions[i], margin)]
                if goals:
                    self.path = self._choose(start, goals[0], vias, margin)
                    if self.path:
                        self._stats["margin"] = margin
                        break
            if not self.path:  # no clear candidate: the straight line to the soonest goal (it meets a branch)
                self.path = [start, res.solutions[order[0]]]
        self._stats["decision_time"] = time.perf_counter() - t0
        self._stats["waypoints"] = len(self.path)

    def _choose(self, start: np.ndarray, goal: np.ndarray, vias: np.ndarray, margin: float) -> list[np.ndarray]:
        """[start, goal] if that line keeps `margin`, else [start, via, goal] for the fastest via that
        does; [] if none."""
        s = self.scene
        if s.segment_clear(start, goal, margin, CHECK_STEP):
            self._stats["straight"] = True
            return [start, goal]
        n = len(vias)
        total = _times(np.broadcast_to(start, (n, 6)), vias) + _times(vias, np.broadcast_to(goal, (n, 6)))
        for j in np.argsort(total, kind="stable"):
            self._stats["candidates_checked"] += 1
            via = vias[j]
            if s.segment_clear(start, via, margin, CHECK_STEP) and s.segment_clear(via, goal, margin, CHECK_STEP):
                self._stats["via"] = True
                return [start, via, goal]
        return []

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Toward the current corner, on to the next once the arm is at rest on it; zeros without a path."""
        v = self.view
        if not self.path:
            return np.zeros(6)
        wp = self.path[self._i]
        at_rest = np.max(np.abs(v.q - wp)) < WAYPOINT_TOL and np.max(np.abs(v.qd)) < STRICT_CORNER_SPEED
        if self._i < len(self.path) - 1 and at_rest:
            self._i += 1
            wp = self.path[self._i]
        return toward(wp, v.q_cmd, v.step_size)

    def stats(self) -> dict[str, Any]:
        """This episode's decision: unreachable, straight line or via-point, candidates checked, time [s]."""
        return dict(self._stats)
