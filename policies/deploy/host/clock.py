"""The controller's clock seen from the host: TELEMETRY ticks mapped to host time."""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np


class McuClock:
    """Maps host time.monotonic() to controller time [s] from TELEMETRY ticks: rate by least squares
    over the recent samples (1 on real hardware, time_scale on the emulator), offset from the least
    delayed of the newest samples."""

    CALIBRATION_SPAN = 0.25  # s of telemetry before the rate is trusted

    def __init__(self, tick: float, window: int = 256) -> None:
        self.tick = tick
        self._samples: deque[tuple[float, float]] = deque(maxlen=window)
        self._lock = threading.Lock()
        self._raw: int | None = None
        self._ticks = 0

    def observe(self, raw_tick: int, host_t: float) -> int:
        """Add a sample; returns the unwrapped tick count (a tick going back restarts the clock)."""
        with self._lock:
            if self._raw is None:
                self._ticks = raw_tick
            else:
                d = (raw_tick - self._raw) & 0xFFFFFFFF
                if d >= 0x80000000:  # went back: the controller restarted
                    self._samples.clear()
                    self._ticks = raw_tick
                else:
                    self._ticks += d
            self._raw = raw_tick
            self._samples.append((host_t, self._ticks * self.tick))
            return self._ticks

    @property
    def ticks(self) -> int:
        """Controller ticks of the newest TELEMETRY, unwrapped across the 32-bit counter's wrap."""
        return self._ticks

    def span(self) -> float:
        """Host seconds covered by the samples (the rate is trusted from CALIBRATION_SPAN on)."""
        with self._lock:
            return self._samples[-1][0] - self._samples[0][0] if len(self._samples) >= 2 else 0.0

    def rate(self) -> float:
        """Controller seconds per host second: least squares once the samples span 0.1 s, the end
        points' slope before, 1 with too few; within [0.01, 100]."""
        with self._lock:
            s = np.array(self._samples) if len(self._samples) >= 3 else None
        if s is None or s[-1, 0] - s[0, 0] < 0.1:
            return (
                1.0
                if s is None or s[-1, 0] - s[0, 0] <= 0
                else float(np.clip((s[-1, 1] - s[0, 1]) / (s[-1, 0] - s[0, 0]), 0.01, 100))
            )
        t = s[:, 0] - s[:, 0].mean()
        m = s[:, 1] - s[:, 1].mean()
        return float(np.clip((t @ m) / (t @ t), 0.01, 100.0))

    def now(self, host_t: float | None = None) -> float:
        """Controller time [s] that TELEMETRY generated at host_t would carry (minus its delay)."""
        host_t = time.monotonic() if host_t is None else host_t
        r = self.rate()
        with self._lock:
            recent = list(self._samples)[-16:]
        if not recent:
            return 0.0
        offset = max(mcu - r * t for t, mcu in recent)
        return r * host_t + offset
