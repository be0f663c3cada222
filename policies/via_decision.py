"""One planner-free decision: the straight joint line to the goal, or the fastest of K proposed
(via-point, switch) candidates whose predicted motion (policies.via_motion) keeps the margin from every
branch the camera sees (policies.seen_scene). A fixed, small compute: one prediction and one check per
candidate at most, no search tree. Whoever proposes the candidates (uniform draws, a network) is the
only difference between the policies built on it, so their comparison measures the proposer alone."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.robot import params as P
from policies.seen_scene import MARGIN, SeenScene
from policies.via_motion import MAX_SWITCH, MotionModel, switch_steps
from policies.viapoint import CHECK_STEP

#: Joint-space span [rad, m] of a proposal's offset in [-1, 1] from the start-goal midpoint: the whole
#: range, so that every via-point within the joint limits has a code.
OFFSET_SPAN = P.JOINT_UPPER - P.JOINT_LOWER


@dataclass
class Decision:
    """The chosen motion: via (the goal itself for the straight line), switch step, the control steps
    until the arm rests on the goal, and how the choice went."""

    via: np.ndarray
    switch: int
    steps: int
    straight: bool
    clear: bool  # False: no candidate kept clear (the straight line runs anyway)
    margin: float
    checked: int  # candidates checked (the straight line included)


def coarse_to_fine(n: int) -> np.ndarray:
    """The sample indices 0..n-1, every 8th first, then the ones between: a blocked path fails early."""
    idx = np.arange(n)
    return np.concatenate([idx[o::8] for o in (7, 3, 5, 1, 6, 2, 4, 0)])


def thin(samples: np.ndarray, step: float) -> np.ndarray:
    """The samples where the largest joint's travel along the path passes a multiple of `step`, and the last."""
    if len(samples) < 2:
        return samples
    travel = np.concatenate([[0.0], np.cumsum(np.abs(np.diff(samples, axis=0)).max(axis=1))])
    cell = np.floor(travel / step)
    keep = np.flatnonzero(np.diff(cell) > 0) + 1
    return samples[np.append(keep[keep < len(samples) - 1], len(samples) - 1)]


class ViaChecker:
    """Predicts and checks candidate motions against the scene the camera sees (load() it per episode)."""

    def __init__(self, step_size: np.ndarray, control_dt: float = 0.1, margin: float = MARGIN):
        self.motion = MotionModel(step_size, control_dt)
        self.scene = SeenScene()
        self.margin = float(margin)
        self._order: dict[int, np.ndarray] = {}

    def load(self, view) -> None:
        """The fruit and branches the camera sees now (view.seen_layout())."""
        self.scene.load(view)

    def clear(self, samples: np.ndarray, margin: float) -> bool:
        """The setpoints of `samples`, thinned to one per CHECK_STEP of the largest joint's motion (the
        last one kept), keep `margin` from everything seen: checked coarse to fine, the first hit ends it."""
        samples = thin(samples, CHECK_STEP)
        n = len(samples)
        order = self._order.get(n)
        if order is None:
            order = self._order[n] = coarse_to_fine(n)
        s = self.scene
        s.set_margin(margin)
        try:
            touches, data = s.h.arm_touches_world, s.data
            return not any(touches(data, samples[i], branches_only=False) for i in order)
        finally:
            s.set_margin(0.0)

    def margin_for(self, goal: np.ndarray) -> float:
        """The margin kept: the full one, or none where the goal itself is closer (its parent branch)."""
        return self.margin if self.scene.keeps_clear(goal, self.margin) else 0.0

    def ranked(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        vias: np.ndarray,
        switches: np.ndarray,
        margin: float,
        n_best: int = 1,
    ) -> tuple[list[tuple[int, int]], int]:
        """([(candidate index, steps), ...] the n_best fastest clear candidates, fastest first; checks made)."""
        preds = [self.motion.predict(start, v, goal, int(s)) for v, s in zip(vias, switches)]
        steps = np.array([p[1] for p in preds])
        out, checked = [], 0
        for i in np.argsort(steps, kind="stable"):
            if steps[i] > self.motion.max_steps:
                break
            checked += 1
            if self.clear(preds[i][0], margin):
                out.append((int(i), int(steps[i])))
                if len(out) == n_best:
                    break
        return out, checked

    def decide(self, start: np.ndarray, goal: np.ndarray, vias: np.ndarray, switches: np.ndarray) -> Decision:
        """The straight line if it keeps clear, else the fastest clear candidate, else the straight line."""
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        margin = self.margin_for(goal)
        samples, steps = self.motion.predict(start, goal, goal, 0)
        if self.clear(samples, margin):
            return Decision(goal, 0, steps, True, True, margin, 1)
        best, checked = self.ranked(start, goal, vias, switches, margin)
        if best:
            i, n = best[0]
            return Decision(np.asarray(vias[i], float), int(switches[i]), n, False, True, margin, checked + 1)
        return Decision(goal, 0, steps, True, False, margin, checked + 1)


def decode(raw: np.ndarray, start: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A network's K x 7 outputs as candidates: via = start-goal midpoint + clip(raw[:6]) * OFFSET_SPAN
    (within the joint ranges), switch from clip(raw[6]) in [-1, 1] to [1, MAX_SWITCH] steps."""
    a = np.clip(np.asarray(raw, float).reshape(-1, 7), -1.0, 1.0)
    mid = 0.5 * (np.asarray(start, float) + np.asarray(goal, float))
    vias = np.clip(mid + a[:, :6] * OFFSET_SPAN, P.JOINT_LOWER, P.JOINT_UPPER)
    return vias, switch_steps(0.5 * (a[:, 6] + 1.0))


def encode(vias: np.ndarray, switches: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """decode's inverse (up to its clipping): K x 7 values in [-1, 1]; a label for a network."""
    mid = 0.5 * (np.asarray(start, float) + np.asarray(goal, float))
    a = (np.asarray(vias, float) - mid) / OFFSET_SPAN
    s = 2.0 * (np.asarray(switches, float) - 1) / (MAX_SWITCH - 1) - 1.0
    return np.clip(np.column_stack([a, s]), -1.0, 1.0)
