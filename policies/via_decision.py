"""One planner-free decision: the straight joint line to the goal, or the fastest of K proposed
(via-point, switch) candidates whose predicted motion (policies.via_motion) keeps the margin from every
branch the camera sees (policies.seen_scene); where none does, the same at half the margin. A fixed,
small compute: one prediction and at most two checks per candidate, no search tree. Whoever proposes
the candidates (uniform draws, a network) is the only difference between the policies built on it, so
their comparison measures the proposer alone."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numba
import numpy as np

from envs.robot import params as P
from policies.seen_scene import MARGIN, SeenScene
from policies.via_motion import MAX_SWITCH, MotionModel, switch_steps
from policies.viapoint import CHECK_STEP

#: Margin [m] of the decision's second pass, where no candidate keeps the full one: the servos track
#: the setpoints within 5 mrad (tests/policies/test_via_motion.py), a few millimetres at the claws.
FALLBACK_MARGIN = 0.006
#: Margins [m] tried, largest first, near an end closer than the full margin to something seen: as much
#: room for the servos' tracking error as that end leaves.
NEAR_MARGINS = (0.003, 0.001)
#: Joint distance [rad, m] from an end closer than the margin to something seen within which a path need
#: keep only the near margin (NEAR_MARGINS): the pick pose's stem grows from a branch, a few cm off.
RELAX = 0.05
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
    margin: float  # kept from the seen branches [m]: the full one, or FALLBACK_MARGIN (also when none kept clear)
    relaxed: str  # the ends near which no margin was kept (Zones.relaxed)
    checked: int  # candidates checked (the straight line included)


def coarse_to_fine(n: int) -> np.ndarray:
    """The sample indices 0..n-1, every 8th first, then the ones between: a blocked path fails early."""
    idx = np.arange(n)
    return np.concatenate([idx[o::8] for o in (7, 3, 5, 1, 6, 2, 4, 0)])


def thin(samples: np.ndarray, step: float) -> np.ndarray:
    """The samples where the path's travel (summed over samples, each sample's largest joint step)
    passes a multiple of `step`, and the last: consecutive kept samples are at most `step` plus one
    sample's step apart."""
    return samples[_thin(np.ascontiguousarray(samples, float), float(step))] if len(samples) > 1 else samples


@numba.njit(cache=True, nogil=True)
def _thin(samples: np.ndarray, step: float) -> np.ndarray:
    n, m = samples.shape
    keep = np.empty(n, np.int64)
    k, travel, cell = 0, 0.0, 0.0
    for i in range(1, n):
        d = 0.0
        for j in range(m):
            d = max(d, abs(samples[i, j] - samples[i - 1, j]))
        travel += d
        c = np.floor(travel / step)
        if (c > cell and i < n - 1) or i == n - 1:
            keep[k] = i
            k += 1
        cell = c
    return keep[:k]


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

    def clear(self, samples: np.ndarray, zones: "Zones") -> bool:
        """The setpoints of `samples`, thinned to one per CHECK_STEP of the largest joint's motion (the
        last one kept), keep the zones' margin from everything seen, and its near margin within RELAX of a
        relaxed end: checked coarse to fine, the first hit ends it."""
        samples = thin(samples, CHECK_STEP)
        near = zones.near(samples)
        s = self.scene
        touches, data = s.h.arm_touches_world, s.data
        try:
            for margin, part in ((zones.margin, samples[~near]), (zones.near_margin, samples[near])):
                n = len(part)
                if not n:
                    continue
                order = self._order.get(n)
                if order is None:
                    order = self._order[n] = coarse_to_fine(n)
                s.set_margin(margin)
                if any(touches(data, part[i], branches_only=False) for i in order):
                    return False
            return True
        finally:
            s.set_margin(0.0)

    def zones(self, start: np.ndarray, goal: np.ndarray, margin: float | None = None) -> "Zones":
        """`margin` (None: the checker's) along the path; none near an end that is itself closer to
        something seen (the pick pose beside the stem's own branch, the fruit) than the margin: there the
        largest of NEAR_MARGINS that every such end keeps, or none."""
        m = self.margin if margin is None else float(margin)
        keeps = self.scene.keeps_clear
        ends = [None if keeps(e, m) else np.asarray(e, float) for e in (start, goal)]
        relaxed = [e for e in ends if e is not None]
        near = next((n for n in NEAR_MARGINS if n < m and all(keeps(e, n) for e in relaxed)), 0.0)
        return Zones(m, ends[0], ends[1], near if relaxed else 0.0)

    def predict(self, start: np.ndarray, goal: np.ndarray, vias: np.ndarray, switches: np.ndarray) -> list:
        """The predicted (setpoints, steps) of every candidate."""
        return [self.motion.predict(start, v, goal, int(s)) for v, s in zip(vias, switches)]

    def ranked(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        vias: np.ndarray,
        switches: np.ndarray,
        zones: "Zones | Sequence[Zones]",
        n_best: int = 1,
        preds: list | None = None,
    ) -> tuple[list[tuple[int, int]], int]:
        """([(candidate index, steps), ...] the n_best fastest candidates that keep `zones` (every one
        of them, if several), fastest first; checks made). preds: the candidates' predictions where the
        caller has them."""
        every = tuple(zones) if isinstance(zones, (list, tuple)) else (zones,)
        preds = self.predict(start, goal, vias, switches) if preds is None else preds
        steps = np.array([p[1] for p in preds])
        out, checked = [], 0
        for i in np.argsort(steps, kind="stable"):
            if steps[i] > self.motion.max_steps:
                break
            checked += 1
            if all(self.clear(preds[i][0], z) for z in every):
                out.append((int(i), int(steps[i])))
                if len(out) == n_best:
                    break
        return out, checked

    def decide(self, start: np.ndarray, goal: np.ndarray, vias: np.ndarray, switches: np.ndarray) -> Decision:
        """The straight line if it keeps the full margin, else the fastest candidate that does; the
        same at FALLBACK_MARGIN; else the straight line (it meets a branch)."""
        start, goal = np.asarray(start, float), np.asarray(goal, float)
        line, steps = self.motion.predict(start, goal, goal, 0)
        d, checked, zones = self.fastest(start, goal, vias, switches, line=(line, steps))
        return d or Decision(goal, 0, steps, True, False, zones.margin, zones.relaxed, checked)

    @property
    def margins(self) -> tuple[float, ...]:
        """The margins a decision tries, largest first: the full one, then FALLBACK_MARGIN (one if equal)."""
        return tuple(dict.fromkeys((self.margin, min(self.margin, FALLBACK_MARGIN))))

    def fastest(
        self,
        start: np.ndarray,
        goal: np.ndarray,
        vias: np.ndarray,
        switches: np.ndarray,
        line: tuple[np.ndarray, int] | None = None,
    ) -> tuple[Decision | None, int, "Zones"]:
        """(the clear Decision, candidates checked, the zones of the last margin tried): at each of
        `margins` in turn, the straight line if `line` (its predicted setpoints and steps) is given and
        keeps it, else the fastest candidate that does; None where nothing keeps even the last margin."""
        preds, checked = None, 0
        for margin in self.margins:
            zones = self.zones(start, goal, margin)
            if line is not None:
                checked += 1
                if self.clear(line[0], zones):
                    return Decision(goal, 0, line[1], True, True, margin, zones.relaxed, checked), checked, zones
            preds = self.predict(start, goal, vias, switches) if preds is None else preds
            best, n = self.ranked(start, goal, vias, switches, zones, preds=preds)
            checked += n
            if best:
                i, t = best[0]
                via = np.asarray(vias[i], float)
                return Decision(via, int(switches[i]), t, False, True, margin, zones.relaxed, checked), checked, zones
        return None, checked, zones


@dataclass(frozen=True)
class Zones:
    """What a path keeps: `margin` [m] from everything seen, and only `near_margin` within RELAX of the
    ends given (None: the margin holds there too)."""

    margin: float
    start: np.ndarray | None = None
    goal: np.ndarray | None = None
    near_margin: float = 0.0  # kept within RELAX of a relaxed end

    @property
    def relaxed(self) -> str:
        """Which ends are relaxed: none, start, goal or both."""
        return {(False, False): "none", (True, False): "start", (False, True): "goal"}.get(
            (self.start is not None, self.goal is not None), "both"
        )

    def near(self, samples: np.ndarray) -> np.ndarray:
        """Mask of the samples within RELAX (largest joint) of a relaxed end."""
        out = np.zeros(len(samples), bool)
        for end in (self.start, self.goal):
            if end is not None:
                out |= np.abs(samples - end).max(axis=1) < RELAX
        return out


def decode(raw: np.ndarray, start: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A network's K x 7 outputs as candidates: via = start-goal midpoint + clip(raw[:6]) * OFFSET_SPAN
    (within the joint ranges), switch from clip(raw[6]) in [-1, 1] to [1, MAX_SWITCH] steps."""
    raw = np.asarray(raw, float)
    if raw.size == 0 or raw.size % 7:
        raise ValueError(f"raw has {raw.size} values, expected K x 7 (6 via coordinates and a switch per candidate)")
    a = np.clip(raw.reshape(-1, 7), -1.0, 1.0)
    mid = 0.5 * (np.asarray(start, float) + np.asarray(goal, float))
    vias = np.clip(mid + a[:, :6] * OFFSET_SPAN, P.JOINT_LOWER, P.JOINT_UPPER)
    return vias, switch_steps(0.5 * (a[:, 6] + 1.0))


def encode(vias: np.ndarray, switches: np.ndarray, start: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """decode's inverse (up to its clipping): K x 7 values in [-1, 1]; a label for a network."""
    mid = 0.5 * (np.asarray(start, float) + np.asarray(goal, float))
    a = (np.asarray(vias, float) - mid) / OFFSET_SPAN
    s = 2.0 * (np.asarray(switches, float) - 1) / (MAX_SWITCH - 1) - 1.0
    return np.clip(np.column_stack([a, s]), -1.0, 1.0)
