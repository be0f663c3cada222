"""How a live camera's reports (policies.deploy.camera_report's format, one per control period) reach
the host: in memory through a ReportBox (camera and host in one process, as in eval.deploy_check),
or through a file rewritten atomically each frame (write_report; the host's LiveFileTarget reads it).
The emulator and the host both import this module and nothing of each other."""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any


class ReportBox:
    """The newest camera report, handed from the camera's thread to the host's. A report is published
    once and never changed afterwards (the publisher makes a new dict each frame)."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._report: dict[str, Any] | None = None

    def publish(self, report: dict[str, Any]) -> None:
        """Make `report` the newest and wake a host waiting for it."""
        with self._cond:
            self._report = report
            self._cond.notify_all()

    def latest(self) -> dict[str, Any] | None:
        """The newest report, None before the first."""
        with self._cond:
            return self._report

    def wait_newer(self, frame: int, timeout: float) -> None:
        """Return once the newest report's frame is past `frame`, or after `timeout` wall seconds."""
        with self._cond:
            self._cond.wait_for(lambda: _frame_of(self._report) > frame, timeout=max(0.0, timeout))


def _frame_of(report: dict[str, Any] | None) -> int:
    """A report's frame counter, -1 for none (camera_report.frame_stamp requires an int too)."""
    f = None if report is None else report.get("frame")
    return f if isinstance(f, int) and not isinstance(f, bool) else -1


def write_report(path: str | Path, report: dict[str, Any]) -> Path:
    """Write a report atomically (a temporary file renamed over `path`): a reader never sees half of one."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(report, indent=1))
    os.replace(tmp, path)
    return path
