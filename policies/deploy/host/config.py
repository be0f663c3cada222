"""Options of the host adapter (SI units; times in controller seconds unless they say wall)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from envs.config import PickConfig
from envs.robot import params as P

N = P.N_JOINTS


@dataclass
class AdapterConfig:
    """Options of the adapter. Times in controller seconds unless they say wall."""

    pick: PickConfig = field(default_factory=PickConfig)
    max_time: float | None = None  # s of control; default pick.max_steps * control_dt
    q_min: tuple[float, ...] | None = None  # deployment joint range (default Table 1)
    q_max: tuple[float, ...] | None = None
    v_max: tuple[float, ...] | None = None  # default envs.robot.params.V_MAX
    a_max: tuple[float, ...] | None = None
    connect_tries: int = 4  # handshake + config attempts (each the link's own 5 tries)
    watchdog_recoveries: int = 5  # WATCHDOG faults cleared automatically
    rest_speed: float = 2e-3  # |qd| below which the arm counts as at rest (rad/s, m/s)
    no_telemetry_timeout: float = 2.0  # wall s without TELEMETRY before the run ends
    start_timeout: float = 15.0  # wall s for the arm to be at rest before the first step
    settle: bool = True  # after the last step, wait for the arm to stop at its target
    settle_timeout: float = 10.0  # wall s
    log_path: Path | None = None
    progress: bool = False
    #: a live camera (host.live): controller s a control period waits for the frame it expects, and
    #: the control periods without a new frame beyond which the report is stale (the arm stops)
    report_wait: float = 0.05
    max_stale_steps: int = 3

    def validate(self) -> AdapterConfig:
        """Check the options against the hardware (ValueError naming the bad one); returns self
        with `pick` validated."""
        self.pick = self.pick.validate()
        if self.max_time is not None and not (math.isfinite(self.max_time) and self.max_time > 0):
            raise ValueError(f"max_time = {self.max_time!r}: expected seconds > 0")
        lo = np.asarray(self.q_min if self.q_min is not None else P.JOINT_LOWER, float)
        hi = np.asarray(self.q_max if self.q_max is not None else P.JOINT_UPPER, float)
        if lo.shape != (N,) or hi.shape != (N,) or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError("q_min/q_max: expected 6 finite numbers each")
        if np.any(lo < P.JOINT_LOWER) or np.any(hi > P.JOINT_UPPER) or np.any(lo > hi):
            raise ValueError("q_min/q_max must lie within the Table 1 range with q_min <= q_max")
        for name, hw in (("v_max", P.V_MAX), ("a_max", P.A_MAX)):
            v = np.asarray(getattr(self, name) if getattr(self, name) is not None else hw, float)
            if v.shape != (N,) or not np.all(np.isfinite(v) & (v > 0)) or np.any(v > hw * (1 + 1e-9)):
                raise ValueError(f"{name}: expected 6 numbers in (0, {hw.tolist()}]")
        for name in ("rest_speed", "no_telemetry_timeout", "start_timeout", "settle_timeout"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"{name} = {getattr(self, name)!r}: expected a number > 0")
        if not (math.isfinite(self.report_wait) and 0 <= self.report_wait <= 1.0):
            raise ValueError(f"report_wait = {self.report_wait!r}: expected controller seconds in [0, 1]")
        if not (isinstance(self.max_stale_steps, int) and self.max_stale_steps >= 0):
            raise ValueError(f"max_stale_steps = {self.max_stale_steps!r}: expected a whole number >= 0")
        if self.connect_tries < 1 or self.watchdog_recoveries < 0:
            raise ValueError("connect_tries must be >= 1 and watchdog_recoveries >= 0")
        return self

    def limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The deployment's (q_min, q_max, v_max, a_max), the hardware's where not set."""
        g = lambda v, d: np.asarray(v if v is not None else d, float)  # noqa: E731
        return (
            g(self.q_min, P.JOINT_LOWER),
            g(self.q_max, P.JOINT_UPPER),
            g(self.v_max, P.V_MAX),
            g(self.a_max, P.A_MAX),
        )
