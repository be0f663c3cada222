"""What the MCU runs, from the targets the host sent and TELEMETRY's last_applied_seq."""

from __future__ import annotations

from collections import OrderedDict

import numpy as np


class SentTargets:
    """The targets sent by seq, and which one TELEMETRY's last_applied_seq says the MCU runs."""

    def __init__(self, keep: int = 256) -> None:
        self.sent: OrderedDict[int, np.ndarray] = OrderedDict()
        self.keep = keep
        self.applied: int | None = None  # newest seq telemetry confirmed
        #: overtaken by a newer confirmed one without being seen: lost on the wire, or run for less
        #: than a telemetry period (the host cannot tell which)
        self.unconfirmed = 0

    def record(self, seq: int, q1: np.ndarray) -> None:
        """Remember the target of a segment sent as `seq` (only the newest `keep` are kept)."""
        self.sent[seq] = np.array(q1, float)
        while len(self.sent) > self.keep:
            self.sent.popitem(last=False)

    def reject(self, seq: int) -> bool:
        """A NACKed segment: never ran."""
        return self.sent.pop(seq, None) is not None

    def confirm(self, last_applied: int) -> None:
        """TELEMETRY says last_applied runs: forget what was sent before it."""
        if last_applied == self.applied or last_applied not in self.sent:
            return
        for seq in list(self.sent):
            if seq == last_applied:
                break
            del self.sent[seq]
            self.unconfirmed += seq != self.applied
        self.applied = last_applied

    def running(self) -> np.ndarray | None:
        """The target the MCU runs toward (None before the first confirmed segment)."""
        return None if self.applied is None else self.sent.get(self.applied)
