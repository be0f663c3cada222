"""The camera's report on disk: the cut pose and the branches the camera sees, as the JSON file that
the emulator's twin writes and the host reads (format string TARGET_FORMAT, written and checked here).

Base frame and metres for the target; the layout in the world frame (z up from the ground). The
emulator and the host both import this module and nothing of each other.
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


def report_dict(target: Target, layout: Layout, valid: float = 1.0, age: int = 0, **meta: Any) -> dict[str, Any]:
    """A camera report as the target file holds it (TARGET_FORMAT), with free-form metadata."""
    return {"format": TARGET_FORMAT, **meta, "target": target_to_dict(target), "camera": {"valid": valid, "age": age},
            "layout": layout_to_dict(layout)}  # fmt: skip


def check_format(d: dict, source: str) -> None:
    """A target file names TARGET_FORMAT, or no format (written by hand); anything else is refused."""
    fmt = d.get("format")
    if fmt is not None and fmt != TARGET_FORMAT:
        raise TargetError(f"{source}: format {fmt!r}, expected {TARGET_FORMAT!r} (or none)")
