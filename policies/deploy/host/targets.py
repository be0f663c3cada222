"""Where the host's target comes from: a camera-report file, a report in memory, or a pose on the
command line (policies.deploy.camera_report holds the file format); a live camera's reports, one per
control period, come through host.live."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from envs.observation import Target
from envs.robot import kinematics as K
from envs.scene.orchard import Layout
from policies.deploy.camera_report import (
    TargetError,
    bare_layout,
    camera_flags,
    check_format,
    frame_stamp,
    layout_from_dict,
    target_from_dict,
)


def ik_goal(t: Target, q_ref: np.ndarray) -> np.ndarray:
    """The IK solution of a target closest to q_ref (claw roll mod 90 deg as the scripted policy)."""
    from policies.base import roll_for

    res = K.solve_ik(t.point, approach=t.approach, roll=roll_for(t))
    if not res.reachable:
        raise TargetError(f"target {np.round(t.point, 4).tolist()} m is unreachable: {res.reason}")
    return res.closest(q_ref)


@dataclass
class TargetInfo:
    """What the camera reports: the cut pose (with its IK joints), the seen layout, validity, age; a
    live camera's frame, time [s], branch ages (one per layout branch) and clearance layout."""

    target: Target
    layout: Layout
    valid: float = 1.0
    age: int = 0
    source: str = ""
    frame: int | None = None
    time: float | None = None
    ages: np.ndarray | None = None
    clearance: Layout | None = None


#: Largest distance [m] between target.point and the TCP of target.q that a report may hold. The
#: camera's own report carries a first-order IK of its estimate, up to 70 mm off (300 default-mix
#: scenes at reset), so the bound is loose; it catches a q that belongs to another target.
Q_POINT_TOL = 0.15


class TargetSource(Protocol):
    """Where the camera's report comes from; `q_ref` picks the IK solution when the report has no joints."""

    def get(self, q_ref: np.ndarray) -> TargetInfo:
        """The camera's current report; TargetError if there is none or it makes no sense."""
        ...


def target_info(d: dict, q_ref: np.ndarray, source: str, layouts: dict | None = None) -> TargetInfo:
    """A TargetInfo from a target-file object (see FileTarget; a live camera's fields too).
    `layouts`: a cache of parsed layouts by their JSON object, so that an unchanged layout stays the
    same Layout object from report to report (as the env's seen_layout() does)."""
    if not isinstance(d, dict):
        raise TargetError(f"{source}: expected a JSON object")
    check_format(d, source)
    frame, stamp = frame_stamp(d, source)
    t = target_from_dict(d.get("target", d), f"{source}: target")
    if t.q is None:
        t = Target(t.point, t.approach, t.roll_ref, ik_goal(t, q_ref))
    else:
        off = float(np.linalg.norm(K.fk_unchecked(t.q)[:3, 3] - t.point))
        if off > Q_POINT_TOL:
            raise TargetError(
                f"{source}: target.q puts the TCP {1000 * off:.0f} mm from target.point "
                f"{np.round(t.point, 4).tolist()} m (more than {1000 * Q_POINT_TOL:.0f} mm): they must name the same "
                "pose (leave out q to solve the IK)"
            )
    lay = _layout(d, "layout", source, layouts) if d.get("layout") else bare_layout(t)
    valid, age, ages = camera_flags(d, len(lay.branches), source)
    clear = _layout(d, "clearance_layout", source, layouts) if d.get("clearance_layout") else None
    if clear is not None and len(clear.branches) != len(lay.branches):
        raise TargetError(
            f"{source}: clearance_layout has {len(clear.branches)} branches, expected the layout's {len(lay.branches)} "
            "(the same cladodes, where they are now)"
        )
    return TargetInfo(t, lay, valid, age, source, frame, stamp, ages, clear)


def _layout(d: dict, key: str, source: str, cache: dict | None) -> Layout:
    """d[key] as a Layout, the cached one where `cache` holds that very JSON object (or an equal one)."""
    raw = d[key]
    if cache is not None:
        held = cache.get(key)
        if held is not None and (held[0] is raw or held[0] == raw):
            return held[1]
    lay = layout_from_dict(raw, f"{source}: {key}")
    if cache is not None:
        cache[key] = (raw, lay)
    return lay


def _read_once(raw: object, what: str, reader: str) -> None:
    """TargetError if `raw` is a live camera's report (it carries `frame`, rewritten each control
    period): a source read once must not act on it; the message starts with `what` and names `reader`,
    the source that reads those."""
    if isinstance(raw, dict) and "frame" in raw:
        raise TargetError(f"{what} a live camera's report (it carries 'frame'): read it with {reader}, not once")


class FileTarget:
    """A target JSON file, the emulator's twin file (--target-out) or one written by hand:

        {"target": {"point": [x, y, z], "approach": [ax, ay, az], "roll_ref": [..] | "roll_deg": r,
                    "q": [6 joints, optional: else the IK solution closest to the arm]},
         "layout": {"fruit": {...}, "row_x": x, "branches": [...]}   (optional: the seen branches),
         "camera": {"valid": 1, "age": 0}}                             (optional)

    Base frame, metres; the layout in the world frame (z up from the ground, base at 0.58 m). Read once;
    a live camera's report (one with a `frame`) is refused: host.LiveFileTarget reads those."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)

    def get(self, q_ref: np.ndarray) -> TargetInfo:
        """Read the file now (a camera pipeline may rewrite it between runs)."""
        try:
            raw = json.loads(self.path.read_text())
        except FileNotFoundError:
            raise TargetError(f"target file not found: {self.path}") from None
        except (OSError, json.JSONDecodeError) as e:
            raise TargetError(f"target file {self.path}: {e}") from None
        _read_once(raw, f"target file {self.path} is", "--live (host.LiveFileTarget)")
        return target_info(raw, q_ref, str(self.path))


class DictTarget:
    """A target-file object held in memory (for example Emulator.twin())."""

    def __init__(self, data: dict, source: str = "twin") -> None:
        self.data, self.source = data, source

    def get(self, q_ref: np.ndarray) -> TargetInfo:
        """The report held; a live camera's (one with a `frame`) is refused: host.LiveTarget reads those."""
        _read_once(self.data, f"{self.source}:", "host.LiveTarget")
        return target_info(self.data, q_ref, self.source)


class PoseTarget:
    """A cut pose given directly (CLI: "x y z ax ay az roll_deg", metres and degrees)."""

    def __init__(self, point, approach, roll_deg: float = 0.0, q=None) -> None:
        d = {
            "point": list(np.asarray(point, float)),
            "approach": list(np.asarray(approach, float)),
            "roll_deg": roll_deg,
        }
        if q is not None:
            d["q"] = list(np.asarray(q, float))
        self.data = d

    @classmethod
    def parse(cls, text: str) -> PoseTarget:
        """From the CLI's "x y z ax ay az roll_deg" (metres, a direction, degrees)."""
        parts = text.replace(",", " ").split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            raise TargetError(f"--target {text!r}: expected 7 numbers 'x y z ax ay az roll_deg'") from None
        if len(vals) != 7 or not all(math.isfinite(v) for v in vals):
            raise TargetError(
                f"--target {text!r}: expected 7 finite numbers 'x y z ax ay az roll_deg', got {len(vals)}"
            )
        return cls(vals[:3], vals[3:6], vals[6])

    def get(self, q_ref: np.ndarray) -> TargetInfo:
        """The pose, with the IK solution closest to q_ref unless joints were given."""
        return target_info({"target": self.data}, q_ref, "command line")
