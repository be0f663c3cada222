"""The camera's report on disk: the cut pose and the branches the camera sees, as the JSON file that
the emulator's twin writes and the host reads (format string TARGET_FORMAT, written and checked here).

Base frame and metres for the target; the layout in the world frame (z up from the ground). The
emulator and the host both import this module and nothing of each other.

A live camera (the living orchard's twin, policies.deploy.emulator.camera) sends one report per
control period with more fields: `frame` (control periods since the episode began, 0 for the reset
frame), `time` (the controller's clock when it was made, s), `camera.branch_ages` (detection="live":
control steps since each layout branch was last seen) and `clearance_layout` (where the seen
cladodes are now, which the environment measures the arm's clearances to; absent: the layout).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from envs.observation import Target
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.scene.orchard import Branch, Fruit, Layout
from envs.scene.sampler import BASE

TARGET_FORMAT = "dragonpick-target/1"
#: Row of the stakes and cable when a target file gives no layout (x of the row frame in the MJCF).
DEFAULT_ROW_X = -1.2
N = P.N_JOINTS


class TargetError(ValueError):
    """A target source that cannot be read or whose pose the arm cannot reach."""


def _vec(d: dict, key: str, n: int, what: str) -> np.ndarray:
    try:
        v = np.asarray(d[key], dtype=float)
    except KeyError:
        raise TargetError(f"{what}: missing {key!r}") from None
    except (TypeError, ValueError):
        raise TargetError(f"{what}: {key!r} must be {n} numbers, got {d[key]!r}") from None
    if v.shape != (n,) or not np.all(np.isfinite(v)):
        raise TargetError(f"{what}: {key!r} must be {n} finite numbers, got {d[key]!r}")
    return v


def _unit(v: np.ndarray, what: str) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if n < 1e-9:
        raise TargetError(f"{what} must be a non-zero vector, got {v.tolist()}")
    return v / n


def target_to_dict(t: Target) -> dict[str, Any]:
    """A Target as JSON (base frame, SI): point [m], approach and roll_ref (unit vectors), q."""
    out = {k: np.asarray(getattr(t, k), float).tolist() for k in ("point", "approach", "roll_ref")}
    if t.q is not None:
        out["q"] = np.asarray(t.q, float).tolist()
    return out


def roll_ref_from_deg(approach: np.ndarray, roll_deg: float) -> np.ndarray:
    """The claws' reference direction for a roll [deg] about the approach axis (0: base +z projected)."""
    return K.tool_rotation(approach, math.radians(roll_deg))[:, 0]


def target_from_dict(d: dict, what: str = "target") -> Target:
    """Inverse of target_to_dict; `roll_deg` may stand for roll_ref, and q may be missing (None)."""
    if not isinstance(d, dict):
        raise TargetError(f"{what} must be a JSON object, got {type(d).__name__}")
    point = _vec(d, "point", 3, what)
    approach = _unit(_vec(d, "approach", 3, what), f"{what}: approach")
    if "roll_ref" in d:
        ref = _vec(d, "roll_ref", 3, what)
        ref = ref - approach * (ref @ approach)
        roll_ref = _unit(ref, f"{what}: roll_ref (normal to the approach axis)")
    elif "roll_deg" in d:
        try:
            roll = float(d["roll_deg"])
        except (TypeError, ValueError):
            raise TargetError(f"{what}: roll_deg must be a number, got {d['roll_deg']!r}") from None
        if not math.isfinite(roll):
            raise TargetError(f"{what}: roll_deg must be finite")
        roll_ref = roll_ref_from_deg(approach, roll)
    else:
        raise TargetError(f"{what}: needs 'roll_ref' (unit vector) or 'roll_deg'")
    q = _vec(d, "q", N, what) if d.get("q") is not None else None
    if q is not None:
        try:
            K.check_q(q, name=f"{what}.q")
        except ValueError as e:
            raise TargetError(str(e)) from None
    return Target(point, approach, roll_ref, q)


def layout_to_dict(lay: Layout) -> dict[str, Any]:
    """A layout as the target file's JSON object (world frame, metres); layout_from_dict reads it back."""
    f = lay.fruit
    return {
        "frame": "world",
        "fruit": {
            "cut_point": np.asarray(f.cut_point).tolist(),
            "axis": np.asarray(f.axis).tolist(),
            "stem_ref": np.asarray(f.stem_ref).tolist(),
            "length": f.length,
            "radius": f.radius,
            "stem_length": f.stem_length,
            "embed": f.embed,
        },
        "row_x": float(lay.row_x),
        "branches": [
            {
                "start": np.asarray(b.start).tolist(),
                "direction": np.asarray(b.direction).tolist(),
                "length": float(b.length),
                "wing_width": float(b.wing_width),
                "wing0": np.asarray(b.wing0).tolist(),
            }
            for b in lay.branches
        ],
    }


def layout_from_dict(d: dict, what: str = "layout") -> Layout:
    """The Layout of a target file's layout object; TargetError naming the field (under `what`) that
    is missing or malformed."""
    if not isinstance(d, dict):
        raise TargetError(f"{what} must be a JSON object")
    try:
        fd = d["fruit"]
        fruit = Fruit(
            cut_point=_vec(fd, "cut_point", 3, f"{what}.fruit"),
            axis=_unit(_vec(fd, "axis", 3, f"{what}.fruit"), f"{what}.fruit.axis"),
            stem_ref=_unit(_vec(fd, "stem_ref", 3, f"{what}.fruit"), f"{what}.fruit.stem_ref"),
            **{k: float(fd[k]) for k in ("length", "radius", "stem_length", "embed") if k in fd},
        )
        branches = []
        for i, b in enumerate(d.get("branches", [])):
            w = f"{what}.branches[{i}]"
            length, width = float(b["length"]), float(b["wing_width"])
            if not (0 < length < 10 and 0 < width < 1):
                raise TargetError(f"{w}: length {length} m / wing_width {width} m out of range")
            branches.append(Branch(_vec(b, "start", 3, w), _unit(_vec(b, "direction", 3, w), f"{w}.direction"),
                                   length, width, _unit(_vec(b, "wing0", 3, w), f"{w}.wing0")))  # fmt: skip
        return Layout(fruit, float(d.get("row_x", DEFAULT_ROW_X)), tuple(branches))
    except (KeyError, TypeError, ValueError) as e:
        if isinstance(e, TargetError):
            raise
        raise TargetError(f"{what}: {type(e).__name__}: {e}") from None


def bare_layout(t: Target) -> Layout:
    """The layout of a target without seen branches: only the fruit, hanging at the cut point."""
    return Layout(Fruit(t.point + BASE, -t.approach, t.roll_ref), DEFAULT_ROW_X, ())


def report_dict(
    target: Target,
    layout: Layout | dict[str, Any],
    valid: float = 1.0,
    age: int = 0,
    *,
    ages: np.ndarray | None = None,
    clearance: Layout | dict[str, Any] | None = None,
    frame: int | None = None,
    time: float | None = None,
    **meta: Any,
) -> dict[str, Any]:
    """A camera report as the target file holds it (TARGET_FORMAT), with free-form metadata; a live
    camera's fields (module docstring) where given. Layouts may come as layout_to_dict's objects."""
    d: dict[str, Any] = {"format": TARGET_FORMAT, **meta}
    if frame is not None:
        d["frame"] = int(frame)
    if time is not None:
        d["time"] = float(time)
    d["target"] = target_to_dict(target)
    d["camera"] = {"valid": float(valid), "age": int(age)}
    if ages is not None:
        d["camera"]["branch_ages"] = [int(a) for a in ages]
    d["layout"] = layout if isinstance(layout, dict) else layout_to_dict(layout)
    if clearance is not None:
        d["clearance_layout"] = clearance if isinstance(clearance, dict) else layout_to_dict(clearance)
    return d


def camera_flags(d: dict, n_branches: int, what: str) -> tuple[float, int, np.ndarray | None]:
    """(valid, age, branch ages or None) of a report's `camera` object, checked: valid in [0, 1], age
    and each branch age a whole number >= 0, one branch age per layout branch (`n_branches`)."""
    cam = d.get("camera") or {}
    if not isinstance(cam, dict):
        raise TargetError(f"{what}: camera must be a JSON object, got {cam!r}")
    valid, age = cam.get("valid", 1.0), cam.get("age", 0)
    if not isinstance(valid, (int, float)) or not 0.0 <= valid <= 1.0:  # true/false too: 1/0
        raise TargetError(f"{what}: camera.valid = {valid!r}, expected a number in [0, 1] (1: this frame detected)")
    if not _count(age):
        raise TargetError(f"{what}: camera.age = {age!r}, expected a whole number of control steps >= 0")
    ages = cam.get("branch_ages")
    if ages is None:
        return float(valid), int(age), None
    if not isinstance(ages, list) or len(ages) != n_branches:
        got = f"{len(ages)} entries" if isinstance(ages, list) else repr(ages)
        raise TargetError(f"{what}: camera.branch_ages has {got}, expected one per layout branch ({n_branches})")
    bad = [a for a in ages if not _count(a)]
    if bad:
        raise TargetError(f"{what}: camera.branch_ages holds {bad[0]!r}, expected whole numbers of control steps >= 0")
    return float(valid), int(age), np.array(ages, dtype=np.int64)


def frame_stamp(d: dict, what: str) -> tuple[int | None, float | None]:
    """(frame, time) of a live report, None where absent; TargetError for a frame that is not an
    integer >= 0 (a JSON int, as live_report's ReportBox and host.live read it) or a time that is not a
    finite number of seconds."""
    frame, t = d.get("frame"), d.get("time")
    if frame is not None and (not isinstance(frame, int) or not _count(frame)):
        raise TargetError(f"{what}: frame = {frame!r}, expected a whole number >= 0 (control periods since reset)")
    if t is not None and (isinstance(t, bool) or not isinstance(t, (int, float)) or not math.isfinite(t)):
        raise TargetError(f"{what}: time = {t!r}, expected a finite number of seconds on the controller's clock")
    return (None if frame is None else int(frame)), (None if t is None else float(t))


def _count(x: Any) -> bool:
    """x is a whole number >= 0 (an int, or a float with no fraction)."""
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return False
    return math.isfinite(x) and x >= 0 and float(x).is_integer()


def check_format(d: dict, source: str) -> None:
    """A target file names TARGET_FORMAT, or no format (written by hand); anything else is refused."""
    fmt = d.get("format")
    if fmt is not None and fmt != TARGET_FORMAT:
        raise TargetError(f"{source}: format {fmt!r}, expected {TARGET_FORMAT!r} (or none)")
