"""RRT-Connect baseline (the paper's host ran RRT-Connect on ROS, Sec. 5.1): OMPL plans a joint-space
path around the branches the camera sees, collision-checked in a MuJoCo copy of that scene, the
path is simplified, and each straight piece is run by the trapezoid motion law. With `plans` > 1 it
plans several times and keeps the path that runs fastest (MoveIt's num_planning_attempts).

ReplanningRRTPolicy ("rrt_connect_replan") gets what the live camera of DragonFruitPick-v1 gives: it
re-plans when the seen branches or the target change, paying each plan's time (its state checks
times CHECK_COST) by holding the arm."""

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
from envs.target import Target
from policies.base import RobotView, roll_for, toward
from policies.seen_scene import MARGIN, SEGMENT_STEP, STRICT_CORNER_SPEED, WAYPOINT_TOL, SeenScene

__all__ = [
    "CHECK_COST",
    "CORNER_RULES",
    "MARGIN",
    "MAX_PLANS",
    "RETRY_STEPS",
    "RRTConnectPolicy",
    "ReplanningRRTPolicy",
    "path_time",
]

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
        reachable, path = self._plan_to(view.q_cmd, view.camera_target)
        self.path, planned = path or [], path is not None
        self._stats = {"unreachable": not reachable, "planned": False, "planning_time": 0.0}
        self._stats.update(
            planned=planned,
            planning_time=time.perf_counter() - t0,
            checks=self._checks,
            waypoints=len(self.path),
            path_time=path_time(self.path),
        )
        self._i = 1
        self.settling = False

    def _plan_to(self, q_start: np.ndarray, cam: Target) -> tuple[bool, list[np.ndarray] | None]:
        """(reachable, path): IK of the cut pose `cam`, then a path from q_start to the solution the
        trapezoid reaches soonest among those clear of the seen scene, with the margin, else without
        it (None: unreachable, or no path either way). The scene must be loaded; checks are counted."""
        res = K.solve_ik(cam.point, approach=cam.approach, roll=roll_for(cam))
        if not res.reachable:
            return False, None
        start = _quantize(q_start)
        solutions = [_quantize(g) for g in res.solutions]
        order = np.argsort(np.max(np.abs(res.solutions - start) / P.V_MAX, axis=1))
        found = None
        for margin in (self.margin, 0.0):  # near the fruit the parent branch may be closer than the margin
            self._set_margin(margin)
            goals = [solutions[i] for i in order if self.valid(solutions[i])]
            if goals and self.valid(start):
                found = self._best_plan(start, goals[0])
                if found is not None:
                    break
        self._set_margin(0.0)
        return True, found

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


#: Wall time [s] paid per state check of an RRT-Connect (re-)plan: a plan's planning_time over its
#: `checks` (OMPL's tree work and the path simplification included), the fastest of 5 identical
#: plans per scene (contention only adds), summed over heavy scenes 0-19 of DragonFruitPick-v1, both
#: its defaults and preset="living": 12.4 and 12.6 us on the development machine (2-core AMD EPYC;
#: valid() alone 7.9 us; loaded by other processes, single runs took up to 38 us). Fixed, so that
#: the planning time the re-planning baseline pays is deterministic: 40_000 checks are 0.5 s.
CHECK_COST = 12.5e-6
#: The re-planning baseline's "changed": a branch appeared or disappeared, a seen branch's corner
#: point (either end of its centre line, or wing 0's edge at either end) moved more than CHANGE_MOVE
#: [m], or the camera's target point moved more than CHANGE_MOVE or its approach axis or roll
#: reference turned more than CHANGE_TURN [rad]. 5 deg, not 2: in the still world (v1's defaults,
#: seeds 0-29, 100 steps each) the report's per-step jitter turns the approach or the roll reference
#: more than 2 deg from the first report on 17 % of the steps, more than 5 deg on none, and moves the
#: point at most 5.7 mm; the tolerances are 15 mm, 15 and 20 deg.
CHANGE_MOVE = 0.01
CHANGE_TURN = np.deg2rad(5.0)
#: After a re-plan that found no path (or an unreachable target), the next try comes this many
#: control steps after it at the soonest (and not before its planning time is paid).
RETRY_STEPS = 10


def _branch_points(br: Any) -> np.ndarray:
    """A cladode's corner points: both ends of its centre line and wing 0's edge at both ends."""
    end = br.start + br.direction * br.length
    wing = br.wing0 * br.wing_width
    return np.array([br.start, end, br.start + wing, end + wing])


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.arccos(np.clip(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0)))


def layout_changed(a: Any, b: Any, move: float = CHANGE_MOVE) -> bool:
    """Seen layout b differs from a: another number of branches, or a branch (in order) whose corner
    point moved more than `move` [m]."""
    if len(a.branches) != len(b.branches):
        return True
    return any(np.max(np.abs(_branch_points(x) - _branch_points(y))) > move for x, y in zip(a.branches, b.branches))


def target_changed(a: Target, b: Target, move: float = CHANGE_MOVE, turn: float = CHANGE_TURN) -> bool:
    """Camera report b differs from a: point moved more than `move` [m], approach or roll reference
    turned more than `turn` [rad]."""
    return bool(
        np.linalg.norm(np.asarray(b.point) - a.point) > move
        or _angle(a.approach, b.approach) > turn
        or _angle(a.roll_ref, b.roll_ref) > turn
    )


class ReplanningRRTPolicy(RRTConnectPolicy):
    """RRT-Connect that re-plans when what the camera sees changes (DragonFruitPick-v1's live camera,
    the fruit swaying in the wind), at most once per control step, and pays each plan's time in
    simulated time.

    Each act() compares view.seen_layout() and view.camera_target with what the current path was
    planned (or last checked) against (layout_changed, target_changed). When changed, the remaining
    path (from q_cmd through the waypoints left, its goal replaced by the IK solution of the new
    target nearest the old goal) is checked against the new seen layout at margin 0 (SeenScene's
    segment test, cheap: not paid, counted in `clear_checks`); kept if clear, else re-planned from
    q_cmd to the IK of the current target, as reset() plans. Every plan, the one at reset included,
    costs its state checks times CHECK_COST: the arm holds (act returns zeros, the joint target stays
    put) for ceil(cost / control_dt) control steps, the step that planned the first of them, before
    following the new path. A plan that finds no path holds, and is tried again RETRY_STEPS steps
    after it at the soonest (the episode then times out). Re-plan k of an episode re-seeds OMPL from
    the episode's seed and k, so a seed gives one episode."""

    name = "rrt_connect_replan"

    def __init__(self, seed: int = 0, check_cost: float = CHECK_COST, retry_steps: int = RETRY_STEPS, **kw: Any):
        check_number("retry_steps", retry_steps, 1, 10_000, integer=True)
        check_number("check_cost", check_cost, 0, 1.0)
        self.check_cost, self.retry_steps = check_cost, retry_steps
        super().__init__(seed=seed, **kw)
        #: per plan: (control step it ran at, re-plan index (0: at reset), checks, hold steps, found a path)
        self.log: list[tuple[int, int, int, int, bool]] = []

    def set_episode_seed(self, seed: int) -> None:
        """Seed OMPL for the episode's first plan; re-plan k re-seeds from (seed, k)."""
        self._episode_seed = int(seed)
        RRTConnectPolicy.set_episode_seed(seed)

    def _reseed(self, k: int) -> None:
        state = np.random.SeedSequence([self._episode_seed % 2**32, k]).generate_state(1)[0]
        RRTConnectPolicy.set_episode_seed(int(state))

    def hold_steps(self, checks: int) -> int:
        """Control steps that a plan of `checks` state checks holds the arm for."""
        return int(np.ceil(checks * self.check_cost / self.view.control_dt - 1e-9))

    def reset(self, view: RobotView) -> None:
        """Plan as rrt_connect does (the same path for the same seed), then hold while that plan's
        time is paid."""
        super().reset(view)
        self.log = []
        self._step = 0
        self._replans = self._failed = self._kept = self._goal_updates = 0
        self._clear_checks = self._max_clear_checks = self._paid = 0
        self._total_checks = self._checks
        self._seen_ref, self._target_ref = view.seen_layout(), view.camera_target
        self._hold = self._pay(0, self._checks, bool(self.path))
        self._retry_at = None if self.path else max(self._hold, self.retry_steps)

    def _pay(self, k: int, checks: int, found: bool) -> int:
        hold = self.hold_steps(checks)
        self.log.append((self._step, k, checks, hold, found))
        return hold

    def _goal_for(self, cam: Target, near: np.ndarray) -> np.ndarray | None:
        """The IK solution of `cam` nearest `near` (in trapezoid time), None if unreachable."""
        res = K.solve_ik(cam.point, approach=cam.approach, roll=roll_for(cam))
        if not res.reachable:
            return None
        i = int(np.argmin(np.max(np.abs(res.solutions - near) / P.V_MAX, axis=1)))
        return _quantize(res.solutions[i])

    def _remaining_clear(self, path: list[np.ndarray]) -> bool:
        """The polyline `path` keeps margin 0 from the seen scene (its start and every segment)."""
        n = 1 + sum(max(1, int(np.ceil(np.max(np.abs(b - a)) / SEGMENT_STEP))) for a, b in zip(path, path[1:]))
        self._clear_checks += n
        self._max_clear_checks = max(self._max_clear_checks, n)
        return self.keeps_clear(path[0], 0.0) and all(self.segment_clear(a, b, 0.0) for a, b in zip(path, path[1:]))

    def _update(self) -> None:
        """React to what the camera sees now: keep, amend or re-plan the path (or retry a failed plan)."""
        v = self.view
        seen, cam = v.seen_layout(), v.camera_target
        moved = target_changed(self._target_ref, cam)
        if not self.path:  # a failed plan: tried again once RETRY_STEPS have passed, whatever changed
            if self._retry_at is None or self._step < self._retry_at:
                return
        elif not moved and not layout_changed(self._seen_ref, seen):
            return
        self._load_seen(v)
        self._seen_ref, self._target_ref = seen, cam
        if self.path:
            goal = self._goal_for(cam, self.path[-1]) if moved else self.path[-1]
            if goal is not None:
                rest = [np.asarray(v.q_cmd, float)] + self.path[self._i : -1] + [goal]
                if self._remaining_clear(rest):
                    self._kept += 1
                    if moved:
                        self._goal_updates += 1
                        self.path = self.path[:-1] + [goal]
                    return
        # re-plan from the joint target, to the IK of the current target
        self._replans += 1
        self._reseed(self._replans)
        self._checks = 0
        _, path = self._plan_to(v.q_cmd, cam)
        self._total_checks += self._checks
        self.path, self._i, self.settling = path or [], 1, False
        self._hold = self._pay(self._replans, self._checks, path is not None)
        self._retry_at = None if path else self._step + max(self._hold, self.retry_steps)
        self._failed += path is None

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Hold while a plan's time is being paid; else look for a change (at most one re-plan per
        step), then follow the path as rrt_connect does."""
        try:
            if self._hold == 0:
                self._update()
            if self._hold > 0:
                self._hold -= 1
                self._paid += 1
                return np.zeros(6)
            return super().act(obs)
        finally:
            self._step += 1

    def stats(self) -> dict[str, Any]:
        """rrt_connect's facts of the first plan, and the re-planning: replans (after reset),
        failed_replans, kept (changes the remaining path was clear of), goal_updates, checks_total
        (every plan's state checks, the first included), hold_steps and hold_time [s] paid,
        clear_checks (the remaining-path tests' configurations, not paid) and the most of one step."""
        return {
            **self._stats,
            "replans": self._replans,
            "failed_replans": self._failed,
            "kept": self._kept,
            "goal_updates": self._goal_updates,
            "checks_total": self._total_checks,
            "hold_steps": self._paid,
            "hold_time": self._paid * self.view.control_dt,
            "clear_checks": self._clear_checks,
            "max_clear_checks_step": self._max_clear_checks,
        }
