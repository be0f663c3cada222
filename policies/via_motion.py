"""The motion a via-point decision commands, predicted before it runs: the joint target walks toward
the via-point for `switch` control steps, then toward the goal; the lower controller re-plans its
trapezoid (envs.robot.trapezoid) from the moving setpoint to the new target every step, so the arm
blends through the via-point instead of stopping on it. `predict` replays that exactly, the
controller's re-plan rule and the env's joint-target step included (envs.robot.trapezoid.walk,
compiled): a candidate's path costs tens of microseconds, so a decision can check several against the
seen branches.

A decision is (via, switch): switch = 0 is the straight line to the goal; a switch past the via's
arrival stops on it (the at-rest corner of policies.viapoint)."""

from __future__ import annotations

import numpy as np

from envs.robot import params as P
from envs.robot.trapezoid import walk

#: Setpoints sampled per control step for the collision check: at the joints' top speed of 30 deg/s
#: and 0.1 s per step, 3 samples are at most 0.017 rad apart (policies.viapoint checks every 0.02).
SAMPLES_PER_STEP = 3
#: Longest switch [control steps] a decision may choose (6 s: past any via-point's arrival).
MAX_SWITCH = 60


class MotionModel:
    """The env's joint-target step and the lower controller's limits, for predict()."""

    def __init__(self, step_size: np.ndarray, control_dt: float = 0.1, max_steps: int = 150):
        step = np.asarray(step_size, float)
        if step.shape != (P.N_JOINTS,) or not np.all(step > 0):
            raise ValueError(f"step_size = {step_size!r}, expected {P.N_JOINTS} positive joint steps")
        self.step, self.dt, self.max_steps = step, float(control_dt), int(max_steps)

    def predict(
        self, start: np.ndarray, via: np.ndarray, goal: np.ndarray, switch: int | np.ndarray
    ) -> tuple[np.ndarray, int]:
        """(setpoints, steps): the setpoints the controller will follow, SAMPLES_PER_STEP per control
        step, and the control steps until it rests on the goal (max_steps + 1 if it never does). A
        chain of via-points (m, 6) takes m non-decreasing switches (envs.robot.trapezoid.walk)."""
        return walk(start, via, goal, switch, self.step, self.dt, self.max_steps, SAMPLES_PER_STEP)

    def steps(self, start: np.ndarray, via: np.ndarray, goal: np.ndarray, switch: int) -> int:
        """Control steps until the setpoint rests on the goal."""
        return self.predict(start, via, goal, switch)[1]


def switch_steps(fraction: np.ndarray | float) -> np.ndarray:
    """A switch in [0, 1] as whole control steps in [1, MAX_SWITCH]."""
    return np.clip(np.rint(1 + np.asarray(fraction) * (MAX_SWITCH - 1)), 1, MAX_SWITCH).astype(int)
