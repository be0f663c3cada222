"""Live camera sources: the camera's newest report, read before every control period (the Adapter
waits a little for a newer frame and stops the arm on a stale or bad one: host.run). In memory
(LiveTarget, a policies.deploy.live_report.ReportBox) or from a file the camera rewrites atomically
(LiveFileTarget). Each report must carry its `frame` counter, its `layout` and its `camera` object
(policies.deploy.camera_report); one that names a `world` must name the host's (`world`, where given)."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from policies.deploy.camera_report import TargetError
from policies.deploy.host.targets import TargetInfo, target_info
from policies.deploy.live_report import ReportBox

#: Wall seconds between two looks at a live report file while waiting for a newer frame.
FILE_POLL = 0.002
#: A live source's `world` when the reports' world is not checked.
_ANY: Any = object()


def _same_world(a: Any, b: Any) -> bool:
    """Two worlds' names are the same: equal, or the same YAML file."""
    if a == b:
        return True
    if isinstance(a, str) and isinstance(b, str) and a.endswith((".yaml", ".yml")):
        try:
            return Path(a).resolve() == Path(b).resolve()
        except OSError:
            return False
    return False


class _LiveSource:
    """What both live sources share: the parse of the newest report (cached while it is the same)."""

    live = True

    def __init__(self, source: str, world: Any = _ANY) -> None:
        self.source = source
        self.world = world  # the host's world (its --world; None: v0's still life); _ANY: not checked
        self._raw: Any = None
        self._info: TargetInfo | None = None
        self._layouts: dict = {}

    def _parse(self, raw: Any, q_ref: np.ndarray) -> TargetInfo:
        if raw is not self._raw or self._info is None:
            if isinstance(raw, dict):
                for key, what in (("frame", "its control period count"), ("layout", "the branches it sees"),
                                  ("camera", "its valid/age flags")):  # fmt: skip
                    if raw.get(key) is None:
                        raise TargetError(f"{self.source}: a live camera report needs {key!r} ({what})")
                if "world" in raw and self.world is not _ANY and not _same_world(raw["world"], self.world):
                    raise TargetError(
                        f"{self.source}: the camera's world is {raw['world']!r}, the host's (--world) {self.world!r}"
                    )
            info = target_info(raw, q_ref, self.source, self._layouts)
            self._raw, self._info = raw, info
        return self._info


class LiveTarget(_LiveSource):
    """A live camera's reports handed over in memory: the newest in a ReportBox (Emulator.reports)."""

    def __init__(self, box: ReportBox, source: str = "live camera", world: Any = _ANY) -> None:
        super().__init__(source, world)
        self.box = box

    def get(self, q_ref: np.ndarray) -> TargetInfo:
        """The newest report; TargetError if there is none yet or it makes no sense."""
        raw = self.box.latest()
        if raw is None:
            raise TargetError(f"{self.source}: no camera report yet")
        return self._parse(raw, q_ref)

    def wait_newer(self, frame: int, timeout: float) -> None:
        """Return once a report past `frame` is there, or after `timeout` wall seconds."""
        self.box.wait_newer(frame, timeout)


class LiveFileTarget(_LiveSource):
    """A live camera's report file, rewritten atomically each frame (the emulator's --target-out with
    --world; policies.deploy.live_report.write_report)."""

    def __init__(self, path: str | Path, world: Any = _ANY) -> None:
        super().__init__(str(path), world)
        self.path = Path(path)
        self._text, self._file_raw = "", None  # the file's last text and its JSON

    def _read(self) -> Any:
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            raise TargetError(f"live camera report not found: {self.path}") from None
        except OSError as e:
            raise TargetError(f"live camera report {self.path}: {e}") from None
        if text != self._text:
            try:
                raw = json.loads(text)
            except json.JSONDecodeError as e:
                raise TargetError(f"live camera report {self.path}: not JSON ({e})") from None
            self._text, self._file_raw = text, raw
        return self._file_raw

    def get(self, q_ref: np.ndarray) -> TargetInfo:
        """The report in the file now; TargetError if it is missing, not JSON or makes no sense."""
        return self._parse(self._read(), q_ref)

    def wait_newer(self, frame: int, timeout: float) -> None:
        """Poll the file until its frame is past `frame`, or `timeout` wall seconds pass."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                raw = self._read()
            except TargetError:
                return  # get() reports it
            f = raw.get("frame") if isinstance(raw, dict) else None
            if not isinstance(f, int) or isinstance(f, bool) or f > frame:
                return
            time.sleep(FILE_POLL)
