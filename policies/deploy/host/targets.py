"""Where the host's target comes from: a camera-report file, a report in memory, or a pose on the
command line (policies.deploy.camera_report holds the file format)."""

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
from policies.deploy.camera_report import TargetError, bare_layout, check_format, layout_from_dict, target_from_dict


def ik_goal(t: Target, q_ref: np.ndarray) -> np.ndarray:
    """The IK solution of a target closest to q_ref (claw roll mod 90 deg as the scripted policy)."""
    from policies.base import roll_for

    res = K.solve_ik(t.point, approach=t.approach, roll=roll_for(t))
    if not res.reachable:
        raise TargetError(f"target {np.round(t.point, 4).tolist()} m is unreachable: {res.reason}")
    return res.closest(q_ref)


@dataclass
class TargetInfo:
    """What the camera reports: the cut pose (with its IK joints), the seen layout, validity, age."""

    target: Target
    layout: Layout
    valid: float = 1.0
    age: int = 0
    source: str = ""


#: Largest distance [m] between target.point and the TCP of target.q that a report may hold. The
#: camera's own report carries a first-order IK of its estimate, up to 70 mm off (300 default-mix
#: scenes at reset), so the bound is loose; it catches a q that belongs to another target.
Q_POINT_TOL = 0.15


class TargetSource(Protocol):
    """Where the camera's report comes from; `q_ref` picks the IK solution when the report has no joints."""

    def get(self, q_ref: np.ndarray) -> TargetInfo:
        """The camera's current report; TargetError if there is none or it makes no sense."""
        ...


def target_info(d: dict, q_ref: np.ndarray, source: str) -> TargetInfo:
    """A TargetInfo from a target-file object (see FileTarget)."""
    if not isinstance(d, dict):
        raise TargetError(f"{source}: expected a JSON object")
    check_format(d, source)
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
    lay = layout_from_dict(d["layout"], f"{source}: layout") if d.get("layout") else bare_layout(t)
    cam = d.get("camera", {}) or {}
    return TargetInfo(t, lay, float(cam.get("valid", 1.0)), int(cam.get("age", 0)), source)


class FileTarget:
    """A target JSON file, the emulator's twin file (--target-out) or one written by hand:

        {"target": {"point": [x, y, z], "approach": [ax, ay, az], "roll_ref": [..] | "roll_deg": r,
                    "q": [6 joints, optional: else the IK solution closest to the arm]},
         "layout": {"fruit": {...}, "row_x": x, "branches": [...]}   (optional: the seen branches),
         "camera": {"valid": 1, "age": 0}}                             (optional)

    Base frame, metres; the layout in the world frame (z up from the ground, base at 0.58 m)."""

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
        return target_info(raw, q_ref, str(self.path))


class DictTarget:
    """A target-file object held in memory (for example Emulator.twin())."""

    def __init__(self, data: dict, source: str = "twin") -> None:
        self.data, self.source = data, source

    def get(self, q_ref: np.ndarray) -> TargetInfo:
        """The report held."""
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
