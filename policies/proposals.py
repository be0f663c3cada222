"""Planner-free picking on DragonFruitPick-v1: at the first step, K (via-point, switch) candidates
from a proposer (uniform draws, or a trained network on the observation), one decision of
policies.via_decision, then the joint target walks toward the via-point and on to the goal (the exact
IK of the camera's cut pose). Where no candidate keeps clear of the seen branches the arm holds still
and the policy reports that it gave up, rather than drive the straight line into a branch. The
uniform proposer is the reference a network must beat with the same K and the same check."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from envs.camera import ExactIK
from envs.robot import params as P
from policies.base import RobotView, toward
from policies.via_decision import Decision, ViaChecker, decode, encode
from policies.via_motion import MAX_SWITCH
from policies.via_refine import Plan, Refinement, polish_round, rescue_round

#: Uniform candidates of a picking cycle's placement and return moves (the network proposes the approach).
CYCLE_K = 256
#: (J1 [rad], lift J2 [m]) shifts tried, nearest first, where a seen branch is on a cycle move's goal
#: pose: the arm turns a little over the collection box, or the fruit drops from another height.
GOAL_SHIFTS = tuple(
    sorted(
        ((j1, lift) for j1 in (0.0, -0.15, 0.15, -0.3, 0.3) for lift in (0.0, -0.08, 0.08, -0.16, 0.16, -0.24, 0.24)),
        key=lambda s: (abs(s[0]) / 0.15 + abs(s[1]) / 0.08, s),
    )
)

#: The episode seed's second stream: a refinement's variations (the first is the proposer's and the cycle's).
REFINE_STREAM = 1

#: proposer(obs, start, goal, k, rng) -> (vias (k, 6), switches (k,))
Proposer = Callable[[np.ndarray, np.ndarray, np.ndarray, int, np.random.Generator], tuple[np.ndarray, np.ndarray]]


def uniform_proposals(obs, start, goal, k: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """k via-points uniform in the joint ranges, switches uniform in 1..MAX_SWITCH steps."""
    return rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER, (k, P.N_JOINTS)), rng.integers(1, MAX_SWITCH + 1, k)


class NetworkProposer:
    """The K candidates a network (obs -> K x 7 raw outputs, policies.via_decision.decode) proposes."""

    def __init__(self, net: Callable[[np.ndarray], np.ndarray], k: int):
        self.net, self.k = net, int(k)

    def __call__(self, obs, start, goal, k: int, rng) -> tuple[np.ndarray, np.ndarray]:
        """The network's candidates for this observation (k and rng unused: it is deterministic)."""
        return decode(self.net(obs), start, goal)


class ProposalPolicy:
    """Straight to the goal, or through the fastest clear one of K proposed via-points (module doc)."""

    env_version = "v1"

    def __init__(self, proposer: Proposer, k: int, name: str, seed: int = 0, refine: Refinement | None = None):
        if not isinstance(k, int) or k < 1:
            raise ValueError(f"k = {k!r}, expected an integer >= 1 (candidates per decision)")
        self.proposer, self.k, self.name = proposer, k, name
        #: later decisions, one per control step (policies.via_refine); none: the first decision runs as taken.
        #: Under `push`, where the view allows pushing, no rescue runs: the arm pushes at once.
        if refine is not None and not isinstance(refine, Refinement):
            raise ValueError(f"refine = {refine!r}, expected a policies.via_refine.Refinement or None")
        self.refine = (refine or Refinement()).validate()
        #: where no candidate keeps clear, drive straight to the goal instead of holding, where the view's
        #: contact rule lets the arm push a cladode aside (contact_rule "gentle"; registry spec NAME+push)
        self.push = False
        self._pushing = False  # this episode: push, and the view allows it
        self.checker: ViaChecker | None = None
        self.ik: ExactIK | None = None
        self.view: RobotView | None = None
        self.decision: Decision | None = None
        self.plan: Plan | None = None
        self.goal = self.start = np.zeros(P.N_JOINTS)
        self._step = 0  # control steps run on the plan
        self._held = 0  # control steps the arm held before it (no clear candidate yet)
        self._codes = np.zeros((0, 7))  # the proposals, for rescue rounds
        self._refine_times: list[float] = []
        self._stats: dict[str, Any] = {}
        self.set_episode_seed(seed)

    def set_episode_seed(self, seed: int) -> None:
        """A randomized proposer, and a refinement's variations, draw from the episode's seed."""
        self._rng = np.random.default_rng(int(seed))
        self._refine_rng = np.random.default_rng([int(seed), REFINE_STREAM])

    def reset(self, view: RobotView) -> None:
        """A new detection: the decision is taken at the first act(), on its observation."""
        if self.checker is None:
            self.dt = float(view.control_dt)
            self.checker = ViaChecker(view.step_size, self.dt)
            self.ik = ExactIK(self.checker.scene.model)
        self.view, self.decision, self.plan, self._step, self._held, self._stats = view, None, None, 0, 0, {}
        self._refine_times = []
        self._pushing = self.push and getattr(view, "contact_rule", "strict") == "gentle"

    def decide(self, obs: np.ndarray) -> Decision:
        """The exact IK of the camera's cut pose, K proposals, the check (timed: decision_time)."""
        t0 = time.perf_counter()
        v, c = self.view, self.checker
        cam = v.camera_target
        goal, exact = self.ik.solve_target(cam)
        start = np.asarray(v.q_cmd, float).copy()
        c.load(v)
        vias, switches = self.proposer(obs, start, goal, self.k, self._rng)
        d = c.decide(start, goal, vias, switches)
        self.goal, self.start, self.decision = goal, start, d
        if self.refine.rescue:
            self._codes = encode(vias, switches, start, goal)
        self._set_plan(d)
        self._stats = {
            # the cut pose has no exact IK (the goal is the nearest reachable pose), or no candidate keeps
            # clear (the arm holds): a policy that gave up (eval.episodes)
            "unreachable": not exact or not (d.clear or self._pushing),
            "pushed": not d.clear and self._pushing,
            "ik_exact": exact,
            "straight": d.straight and d.clear,
            "via": not d.straight,
            "no_clear_candidate": not d.clear,
            "candidates_checked": d.checked,
            "switch": d.switch,
            "predicted_time": d.steps * self.dt,
            "margin": d.margin,
            "relaxed": d.relaxed,
            "decision_time": time.perf_counter() - t0,
        }
        if self.refine.rounds:
            self._stats.update(rescued=False, refine_time=0.0)  # stats() derives hold_steps and polished
        return d

    def _set_plan(self, d: Decision) -> None:
        """The plan of a clear decision, starting now (with polish rounds to come: the zones they keep)."""
        if d.clear:
            zones = self.checker.zones(self.start, self.goal, d.margin) if self.refine.polish else None
            self.plan = Plan.of(d, self._held, zones)

    def _polish_step(self) -> None:
        """This step's polish round, if one is left (the plan's step k runs round k - 1)."""
        i = self._step - 1
        if 0 <= i < len(self.refine.polish):
            with self._timed():
                n, sigma = self.refine.polish[i]
                self._count(
                    polish_round(self.checker, self.start, self.goal, self.plan, self._step, n, sigma, self._refine_rng)
                )

    def _rescue_step(self) -> None:
        """This step's rescue round, if one is left (after h steps held, round h - 1); a found candidate
        starts the plan from the rest the arm held."""
        i = self._held - 1
        if not 0 <= i < len(self.refine.rescue):
            return
        with self._timed():
            n, sigma = self.refine.rescue[i]
            found, checked = rescue_round(
                self.checker, self.start, self.goal, self._codes, n, sigma, self._refine_rng, i * n
            )
            self._count(checked)
            if found is not None:
                self.decision = found
                self._set_plan(found)
                self._stats.update(
                    unreachable=not self._stats["ik_exact"], straight=False, via=True, no_clear_candidate=False,
                    switch=found.switch, margin=found.margin, relaxed=found.relaxed, rescued=True,
                )  # fmt: skip

    @contextlib.contextmanager
    def _timed(self) -> Iterator[None]:
        """Time a later round into refine_time (the slowest one's compute [s])."""
        t0 = time.perf_counter()
        yield
        self._refine_times.append(time.perf_counter() - t0)
        self._stats["refine_time"] = max(self._refine_times)

    def _count(self, checked: int) -> None:
        self._stats["candidates_checked"] += checked

    def plan_move(self, start: np.ndarray, goal: np.ndarray) -> tuple[Decision, np.ndarray]:
        """(decision, goal) of a move of the picking cycle after the cut (placement p2, return p3): the
        goal, or where a seen branch is on it the first of its GOAL_SHIFTS that keeps the margin; then
        the same decision as the approach's, straight or the fastest clear of CYCLE_K uniform
        candidates, against the scene the camera saw. Unlike the approach it never holds: the fruit is
        in the claws, so where nothing keeps clear the move runs straight (and the cycle records the
        contact)."""
        c = self.checker
        c.load(self.view)
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        for j1, lift in GOAL_SHIFTS:
            g = goal.copy()
            g[0] += j1
            g[1] += lift
            inside = bool(np.all(g >= P.JOINT_LOWER) and np.all(g <= P.JOINT_UPPER))
            if inside and c.scene.keeps_clear(g, c.margin):
                goal = g
                break
        vias, switches = uniform_proposals(None, start, goal, CYCLE_K, self._rng)
        return c.decide(start, goal, vias, switches), goal

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Toward the via-point for `switch` steps, then toward the goal; nothing where no candidate
        kept clear (the arm does not drive into a branch it sees), or with `push` under the gentle contact
        rule straight to the goal."""
        if self.view is None:
            raise RuntimeError(f"{self.name}: call reset(view) before act()")
        if self.decision is None:
            self.decide(obs)
        elif self.decision.clear:
            self._polish_step()
        elif not self._pushing:
            self._rescue_step()
        d = self.decision
        if not d.clear and not self._pushing:
            self._held += 1
            return np.zeros(P.N_JOINTS)
        target = self.plan.target(self._step, self.goal) if d.clear else self.goal
        self._step += 1
        v = self.view
        return toward(target, v.q_cmd, v.step_size)

    def stats(self) -> dict[str, Any]:
        """This episode's decision (decision_time in s, predicted_time in s; candidates_checked counts
        every round's; switch is the first decision's). With a refinement also: rescued, polished
        (rounds that found a faster path), hold_steps (steps the arm held before it moved, or the whole
        episode's where it never did), refine_time (the slowest later round [s]); predicted_time is
        then the hold and the final plan's."""
        out = dict(self._stats)
        if out and self.refine.rounds:
            p = self.plan
            if p is None:
                out.update(hold_steps=self._held, polished=0)
            else:
                out.update(hold_steps=p.t0, polished=p.polished, predicted_time=(p.t0 + p.steps) * self.dt)
        return out
