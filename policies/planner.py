"""RRT-Connect baseline (the paper's host ran RRT-Connect on ROS, Sec. 5.1): OMPL plans a joint-space
path around the branches the camera sees, collision-checked in a MuJoCo copy of that scene, the
path is simplified, and each straight piece is run by the trapezoid motion law. With `plans` > 1 it
plans several times and keeps the path that runs fastest (MoveIt's num_planning_attempts)."""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou

from envs.config import check_number
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.robot import trapezoid
from policies.base import RobotView, roll_for, toward
from policies.seen_scene import MARGIN, STRICT_CORNER_SPEED, WAYPOINT_TOL, SeenScene

__all__ = ["CORNER_RULES", "MARGIN", "MAX_PLANS", "RRTConnectPolicy", "path_time"]

ou.setLogLevel(ou.LOG_ERROR)

#: Edge checking resolution as a fraction of the joint box's extent (about 1.2 cm of joint motion,
#: under a wing's thickness plus the margins at the tool's lever).
RESOLUTION = 0.001
#: The planner stops after this many state checks (deterministic), or this much wall time.
MAX_CHECKS = 40_000
SIMPLIFY_CHECKS = 5_000
MAX_TIME = 5.0  # a safety stop only: it makes a run depend on the machine's speed
#: Corner rules, (corner_tol [rad, m], corner_speed [rad/s], corner_check [m]): "strict" stops on each
#: corner (the paper's rest-to-rest trapezoids; the baseline); "loose" counts a corner passed within
#: 5 cm-rad at under 0.3 rad/s (the first residual policies); "checked" is loose only where the line
#: from the arm to the next waypoint keeps the planner's margin, strict elsewhere.
CORNER_RULES = {
    "strict": (WAYPOINT_TOL, STRICT_CORNER_SPEED, 0.0),
    "loose": (0.05, 0.3, 0.0),
    "checked": (0.05, 0.3, MARGIN),
}
#: Most RRT-Connect attempts per episode (`plans`): each costs up to MAX_CHECKS state checks.
MAX_PLANS = 16
#: Start and goal are rounded to this grid [rad, m] before planning: the tree depends chaotically on
#: them, and the robot's float32 telemetry must plan the path the float64 simulation plans.
QUANTUM = 1e-4


def _quantize(q: np.ndarray) -> np.ndarray:
    return np.clip(np.round(np.asarray(q, float) / QUANTUM) * QUANTUM, P.JOINT_LOWER, P.JOINT_UPPER)


def path_time(path: list[np.ndarray]) -> float:
    """Time [s] to run a joint-space polyline corner to corner at rest, each piece a trapezoid at
    the joint limits (the strict baseline's motion; cutting corners saves part of the stops)."""
    return float(sum(trapezoid.plan(a, b).duration for a, b in zip(path, path[1:])))


class RRTConnectPolicy:
    """Plans once per episode from the first detection; follows the path, stopping at its corners
    (or cutting them, with another corner rule)."""

    name = "rrt_connect"

    def __init__(
        self,
        seed: int = 0,
        margin: float = MARGIN,
        max_checks: int = MAX_CHECKS,
        corner_tol: float = WAYPOINT_TOL,
        corner_speed: float = STRICT_CORNER_SPEED,
        corner_check: float = 0.0,
        plans: int = 1,
    ):
        """plans: RRT-Connect runs per episode, each from its own draw of the seeded generator; the
        path that runs fastest (path_time) is kept. corner_tol / corner_speed: how close and slow the
        arm must be to count a corner passed; corner_check > 0 also requires, short of a strict
        arrival, that the straight line from the arm to the next waypoint keeps that margin [m] (the
        corner is cut only where that is safe)."""
        check_number("plans", plans, 1, MAX_PLANS, integer=True)
        self.margin, self.max_checks, self.plans = margin, max_checks, plans
        self.corner_tol, self.corner_speed, self.corner_check = corner_tol, corner_speed, corner_check
        self.set_episode_seed(seed)
        self.scene = SeenScene()  # the planner's collision model; `_checks` counts its valid() calls
        self.model, self.data, self.h = self.scene.model, self.scene.data, self.scene.h
        self.path: list[np.ndarray] = []
        self._stats: dict[str, Any] = {}
        self._i = 1
        #: True while the arm is at a corner it may not cut and must settle on (checked rule)
        self.settling = False

    @classmethod
    def with_corners(cls, rule: str, seed: int = 0, plans: int = 1) -> "RRTConnectPolicy":
        """The baseline with a named corner rule (CORNER_RULES) and `plans` attempts; "strict" with
        one attempt is the baseline itself (MoveIt's default of one planning attempt)."""
        if rule not in CORNER_RULES:
            raise ValueError(f"corner rule {rule!r}, expected one of {sorted(CORNER_RULES)}")
        tol, speed, check = CORNER_RULES[rule]
        p = cls(seed=seed, corner_tol=tol, corner_speed=speed, corner_check=check, plans=plans)
        p.name = "rrt_connect" + ("" if rule == "strict" else f"_{rule}") + ("" if plans == 1 else f"_best{plans}")
        return p

    @staticmethod
    def set_episode_seed(seed: int) -> None:
        """Seed OMPL's generator: with the check budget as the stopping rule, a scene and a seed give
        one path, whatever ran before in the process (OMPL warns about re-seeding; it holds here)."""
        ou.setLogLevel(ou.LOG_NONE)
        ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)
        ou.setLogLevel(ou.LOG_ERROR)

    # -- collision model of the scene as the camera sees it (policies.seen_scene) ------------------
    def _load_seen(self, view: RobotView) -> None:
        self.scene.load(view)

    def _set_margin(self, margin: float) -> None:
        self.scene.set_margin(margin)

    def valid(self, q: np.ndarray) -> bool:
        """A configuration keeps the margin from every seen branch and touches nothing else."""
        self._checks += 1
        return self.scene.valid(q)

    def keeps_clear(self, q: np.ndarray, margin: float) -> bool:
        """Configuration q keeps `margin` from everything seen (not counted as a planning check)."""
        return self.scene.keeps_clear(q, margin)

    def segment_clear(self, a: np.ndarray, b: np.ndarray, margin: float) -> bool:
        """The straight joint-space line a -> b keeps `margin` from everything seen (checked every
        SEGMENT_STEP of the largest joint's motion)."""
        return self.scene.segment_clear(a, b, margin)

    def _corner_passed(self, v: RobotView, wp: np.ndarray) -> bool:
        self.settling = False
        err, speed = np.max(np.abs(v.q - wp)), np.max(np.abs(v.qd))
        if not (err < self.corner_tol and speed < self.corner_speed):
            return False
        if self.corner_check <= 0 or (err < WAYPOINT_TOL and speed < STRICT_CORNER_SPEED):
            return True
        if self.segment_clear(v.q, self.path[self._i + 1], self.corner_check):
            return True
        self.settling = True  # this corner must be reached at rest
        return False

    # -- policy -----------------------------------------------------------------------------------
    def reset(self, view: RobotView) -> None:
        """IK to the camera's target, then a path to the reachable solution the trapezoid reaches
        soonest: with the margin, else without it; no path if both fail."""
        self.view = view
        t0 = time.perf_counter()
        self._checks = 0
        self._load_seen(view)
        cam = view.camera_target
        res = K.solve_ik(cam.point, approach=cam.approach, roll=roll_for(cam))
        self.path, planned = [], False
        self._stats = {"unreachable": not res.reachable, "planned": False, "planning_time": 0.0}
        if res.reachable:
            start = _quantize(view.q_cmd)
            solutions = [_quantize(g) for g in res.solutions]
            order = np.argsort(np.max(np.abs(res.solutions - start) / P.V_MAX, axis=1))
            for margin in (self.margin, 0.0):  # near the fruit the parent branch may be closer than the margin
                self._set_margin(margin)
                goals = [solutions[i] for i in order if self.valid(solutions[i])]
                if goals and self.valid(start):
                    path = self._best_plan(start, goals[0])
                    if path is not None:
                        self.path, planned = path, True
                        break
            self._set_margin(0.0)
        self._stats.update(
            planned=planned,
            planning_time=time.perf_counter() - t0,
            checks=self._checks,
            waypoints=len(self.path),
            path_time=path_time(self.path),
        )
        self._i = 1
        self.settling = False

    def _best_plan(self, start: np.ndarray, goal: np.ndarray) -> list[np.ndarray] | None:
        """The fastest of `plans` paths. The first run stops at max_checks counted from the episode's
        start (the baseline's rule); each further run gets max_checks of its own."""
        paths = [
            self._plan(start, goal, self.max_checks if k == 0 else self._checks + self.max_checks)
            for k in range(self.plans)
        ]
        paths = [p for p in paths if p is not None]
        return min(paths, key=path_time) if paths else None

    def _plan(self, start: np.ndarray, goal: np.ndarray, max_checks: int) -> list[np.ndarray] | None:
        space = ob.RealVectorStateSpace(6)
        bounds = ob.RealVectorBounds(6)
        for j in range(6):
            bounds.setLow(j, float(P.JOINT_LOWER[j]))
            bounds.setHigh(j, float(P.JOINT_UPPER[j]))
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        ss.setStateValidityChecker(lambda s: self.valid(np.array([s[j] for j in range(6)])))
        ss.getSpaceInformation().setStateValidityCheckingResolution(RESOLUTION)
        s0, s1 = space.allocState(), space.allocState()
        for j in range(6):
            s0[j], s1[j] = float(start[j]), float(goal[j])
        ss.setStartAndGoalStates(s0, s1)
        ss.setPlanner(og.RRTConnect(ss.getSpaceInformation()))
        deadline = time.perf_counter() + MAX_TIME
        stop = ob.PlannerTerminationCondition(lambda: self._checks > max_checks or time.perf_counter() > deadline)
        if not ss.solve(stop) or not ss.haveExactSolutionPath():
            return None
        budget = self._checks + SIMPLIFY_CHECKS
        ss.simplifySolution(
            ob.PlannerTerminationCondition(lambda: self._checks > budget or time.perf_counter() > deadline)
        )
        p = ss.getSolutionPath()
        return [np.array([p.getState(i)[j] for j in range(6)]) for i in range(p.getStateCount())]

    @property
    def waypoint(self) -> np.ndarray | None:
        """The path point being driven to (None when there is no path)."""
        return self.path[min(self._i, len(self.path) - 1)] if self.path else None

    @property
    def on_last_piece(self) -> bool:
        """Driving to the goal itself (every corner passed)."""
        return bool(self.path) and self._i >= len(self.path) - 1

    @property
    def waypoint_after(self) -> np.ndarray | None:
        """The path point after `waypoint` (the goal repeats at the end; None without a path)."""
        return self.path[min(self._i + 1, len(self.path) - 1)] if self.path else None

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Step toward the current waypoint, on to the next once its corner is passed; zeros without a path."""
        v = self.view
        if not self.path:
            return np.zeros(6)
        wp = self.path[self._i]
        # Strict: corners are passed at rest, so each piece is the straight line the planner checked.
        if self._i < len(self.path) - 1 and self._corner_passed(v, wp):
            self._i += 1
            wp = self.path[self._i]
        return toward(wp, v.q_cmd, v.step_size)

    def stats(self) -> dict[str, Any]:
        """This episode's planning facts: unreachable, planned, planning and path time [s],
        collision checks, waypoints."""
        return dict(self._stats)
