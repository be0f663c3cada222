"""Later decisions of a planner-free proposal policy, one per control step, each a fixed small compute
(a few predicted and checked candidates, no search tree): `polish` tries variations of the current
via-point from where the arm is now and keeps the fastest clear path that beats the current one (a
chain of via-points, policies.via_motion); `rescue`, where the first decision found no clear
candidate and the arm holds, tries variations of the K proposals. The variations are Gaussian steps
in the network's output space (policies.via_decision.decode), drawn from the episode's seed."""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np

from policies.via_decision import Decision, ViaChecker, Zones, decode, encode
from policies.via_motion import SAMPLES_PER_STEP


@dataclass(frozen=True)
class Refinement:
    """polish: (variations, sigma) of each later step's round while the arm moves on a via-point path;
    rescue: the same while it holds because no candidate kept clear (variations of each proposal in
    turn). sigma in output units of [-1, 1]."""

    polish: tuple[tuple[int, float], ...] = ()
    rescue: tuple[tuple[int, float], ...] = ()

    def validate(self) -> "Refinement":
        """ValueError naming the first bad round."""
        for name in ("polish", "rescue"):
            rounds = getattr(self, name)
            if not isinstance(rounds, tuple):
                raise ValueError(f"refinement {name} = {rounds!r}, expected a tuple of (variations, sigma) rounds")
            for r in rounds:
                ok = (
                    isinstance(r, tuple)
                    and len(r) == 2
                    and isinstance(r[0], numbers.Integral)
                    and not isinstance(r[0], bool)
                    and r[0] >= 1
                    and isinstance(r[1], numbers.Real)
                    and not isinstance(r[1], bool)
                    and 0.0 < r[1] <= 2.0
                )
                if not ok:
                    raise ValueError(f"refinement {name} round {r!r}, expected (variations >= 1, sigma in (0, 2])")
        return self

    @property
    def rounds(self) -> int:
        """Later rounds an episode can take at most: every rescue round, then every polish round."""
        return len(self.polish) + len(self.rescue)


#: The schedule of the `+refine` policies: ten polish rounds of 8 with shrinking steps (the first
#: 1.0 s of motion), four rescue rounds of 8 (the arm holds 0.4 s at most). Chosen on heavy scenes of
#: eval seed 7, none of the committed reports' (docs/reports/training.md).
REFINE = Refinement(
    polish=tuple((8, s) for s in (0.1, 0.08, 0.06, 0.05, 0.04, 0.03, 0.02, 0.015, 0.01, 0.005)),
    rescue=((8, 0.1),) * 4,
)


@dataclass
class Plan:
    """The motion running: toward vias[i] while the plan's own step is below switches[i] (the first such
    i), then the goal; it started `t0` control steps into the episode (after the arm held) and rests on
    the goal `steps` steps after that."""

    vias: list[np.ndarray]
    switches: list[int]
    steps: int
    t0: int = 0
    zones: Zones | None = None
    polished: int = 0  # polish rounds that found a faster path

    @classmethod
    def of(cls, d: Decision, t0: int, zones: Zones | None) -> "Plan":
        """The plan of one decision (the straight line: no via-point)."""
        vias, switches = ([], []) if d.straight else ([np.asarray(d.via, float)], [int(d.switch)])
        return cls(vias, switches, int(d.steps), t0, zones)

    def target(self, k: int, goal: np.ndarray) -> np.ndarray:
        """The joint target's goal at the plan's step k."""
        for v, s in zip(self.vias, self.switches):
            if k < s:
                return v
        return goal


def polish_round(
    c: ViaChecker,
    start: np.ndarray,
    goal: np.ndarray,
    plan: Plan,
    k: int,
    n: int,
    sigma: float,
    rng: np.random.Generator,
) -> int:
    """One polish round at the plan's step k (k periods already ran): n variations of the via-point now
    approached, each one followed from step k on (one whose switch is not past k heads for the goal),
    then the goal. The fastest whose setpoints from step k on keep the plan's zones replaces the plan
    (in place) if it rests on the goal sooner. Returns the candidates checked."""
    if not plan.vias or plan.zones is None or k >= plan.switches[-1]:
        return 0  # the straight line, or already on the way to the goal
    now = plan.target(k, goal)
    code = encode(now[None], np.array([next(s for s in plan.switches if k < s)]), start, goal)[0]
    vias, switches = decode(np.clip(code + rng.normal(0.0, sigma, (n, 7)), -1.0, 1.0), start, goal)
    # the targets of the periods already run, each while it acted
    kept = [(v, min(s, k)) for v, s in zip(plan.vias, plan.switches)]
    kept = [(v, s) for i, (v, s) in enumerate(kept) if s > (kept[i - 1][1] if i else 0)]
    chains = [kept + ([(v, int(s))] if s > k else []) for v, s in zip(vias, switches)]
    preds = [_predict(c, start, goal, ch) for ch in chains]
    checked = 0
    for i in np.argsort([p[1] for p in preds], kind="stable"):
        samples, steps = preds[i]
        if steps >= plan.steps:
            break
        checked += 1
        if c.clear(samples[k * SAMPLES_PER_STEP :], plan.zones):
            plan.vias, plan.switches = [v for v, _ in chains[i]], [s for _, s in chains[i]]
            plan.steps = int(steps)
            plan.polished += 1
            break
    return checked


def _predict(c: ViaChecker, start: np.ndarray, goal: np.ndarray, chain: list) -> tuple[np.ndarray, int]:
    """The predicted (setpoints, steps) of a chain [(via, switch), ...] (empty: the straight line)."""
    if not chain:
        return c.motion.predict(start, goal, goal, 0)
    return c.motion.predict(start, np.array([v for v, _ in chain]), goal, np.array([s for _, s in chain]))


def rescue_round(
    c: ViaChecker,
    start: np.ndarray,
    goal: np.ndarray,
    codes: np.ndarray,
    n: int,
    sigma: float,
    rng: np.random.Generator,
    turn: int,
) -> tuple[Decision | None, int]:
    """One rescue round while the arm holds at `start` (at rest): n variations of the proposals (their
    codes, policies.via_decision.encode), proposal (turn + i) mod K for the i-th; (the fastest that
    keeps the full margin, else FALLBACK_MARGIN, as the decision's checker takes it, or None;
    candidates checked)."""
    base = codes[(turn + np.arange(n)) % len(codes)]
    vias, switches = decode(np.clip(base + rng.normal(0.0, sigma, base.shape), -1.0, 1.0), start, goal)
    d, checked, _ = c.fastest(start, goal, vias, switches)
    return d, checked
