"""The typed record of one evaluated episode and of its picking cycle, and their JSON form.

Per episode (`episodes_detail` in results.json): seed, success, bucket (measured occlusion bucket),
occlusion value (and its view / path parts), collision (any arm contact during the episode),
hard_collision, contact_unseen (the arm touched a branch the camera did not detect), time_s (env
steps * control_dt until the episode ended), energy [J], peak torques (J1..J6), the final pose
errors, the failure reason (eval/episodes.py) and the policy's own stats (planning_time, path_time, ...).
In a world with living-orchard options (PickConfig.living, `python -m eval --world`) also, after
contact_steps, branch_force_peak (N, the largest normal force of an arm-cladode contact) and
fruit_contact (the arm touched the fruit body); other runs' records have neither key, as before.
`to_json` writes the keys of results.json in their order; `from_json` reads them back (files without
the living keys too).

Timing fields (wall clock, not reproducible): `wall` in results.json, per-episode `wall_s`, and the
policy stats' `planning_time`; `strip_timing` removes them.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from envs.jsonable import jsonable

TIMING_KEYS = frozenset({"wall", "wall_s", "planning_time"})
#: the episode keys of a living world only (EpisodeRecord.to_json writes them where they are set)
LIVING_KEYS = ("branch_force_peak", "fruit_contact")
#: what every results.json of one policy holds (eval.failures and eval.replay read them)
RESULTS_KEYS = ("policy", "policy_spec", "mix", "seed", "episodes", "episodes_detail")


def load_results(run_dir: Path | str) -> dict[str, Any]:
    """One policy's results.json (`python -m eval --out DIR`); ValueError naming the path and what is
    wrong: missing (with a hint for a comparison's folder), not JSON, a key or an episode index missing."""
    run_dir = Path(run_dir)
    path = run_dir / "results.json"
    if not path.is_file():
        hint = ""
        if (run_dir / "compare.json").is_file():
            subs = sorted(p.name for p in run_dir.iterdir() if (p / "results.json").is_file())
            hint = f"; {run_dir} is a comparison: give one policy's folder, one of {subs}"
        raise ValueError(f"{path} not found: expected the folder of one policy's evaluation{hint}")
    try:
        res = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    for key in RESULTS_KEYS:
        if not isinstance(res, dict) or key not in res:
            raise ValueError(f"{path} has no {key!r}: expected the results of python -m eval")
    if not isinstance(res["episodes_detail"], list) or not all("index" in r for r in res["episodes_detail"]):
        raise ValueError(f"{path}: expected the results of python -m eval (a list of indexed episodes)")
    return res


def strip_timing(obj: Any) -> Any:
    """A copy of a results structure without its wall-clock fields (TIMING_KEYS)."""
    if isinstance(obj, dict):
        return {k: strip_timing(v) for k, v in obj.items() if k not in TIMING_KEYS}
    if isinstance(obj, list):
        return [strip_timing(v) for v in obj]
    return obj


def _fields_json(obj: Any, skip: tuple[str, ...] = ()) -> dict[str, Any]:
    """A dataclass's fields, in their order, as JSON-ready values (nested records by their to_json)."""
    out = {}
    for f in dataclasses.fields(obj):
        if f.name in skip:
            continue
        v = getattr(obj, f.name)
        out[f.name] = v.to_json() if hasattr(v, "to_json") else jsonable(v)
    return out


@dataclass(frozen=True)
class StageRecord:
    """One stage of the picking cycle: its time, J3-J6 energy and peak torque, contact."""

    time_s: float  # trapezoid duration(s) plus the settle
    motion_s: float  # trapezoid duration(s) only
    energy_j3_j6: tuple[float, ...]
    energy_total: float  # all six joints
    peak_torque_j3_j6: tuple[float, ...]
    contact: bool

    def to_json(self) -> dict[str, Any]:
        """The stage as results.json writes it."""
        return _fields_json(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> StageRecord:
        """The stage from its results.json form."""
        return cls(
            time_s=d["time_s"],
            motion_s=d["motion_s"],
            energy_j3_j6=tuple(d["energy_j3_j6"]),
            energy_total=d["energy_total"],
            peak_torque_j3_j6=tuple(d["peak_torque_j3_j6"]),
            contact=d["contact"],
        )


@dataclass(frozen=True)
class CycleRecord:
    """The picking cycle after a successful approach: the stages p1, cut, p2, p3 and their sum."""

    stages: dict[str, StageRecord]
    cycle_time_s: float
    cut_turn_deg: float

    def to_json(self) -> dict[str, Any]:
        """The cycle as results.json writes it."""
        return {
            "stages": {k: s.to_json() for k, s in self.stages.items()},
            "cycle_time_s": jsonable(self.cycle_time_s),
            "cut_turn_deg": jsonable(self.cut_turn_deg),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> CycleRecord:
        """The cycle from its results.json form."""
        stages = {k: StageRecord.from_json(s) for k, s in d["stages"].items()}
        return cls(stages=stages, cycle_time_s=d["cycle_time_s"], cut_turn_deg=d["cut_turn_deg"])


@dataclass(frozen=True)
class EpisodeRecord:
    """What one episode of one policy did (module docstring); results.json's `episodes_detail` rows."""

    index: int
    seed: int  # the env seed (eval.episodes.episode_seed)
    success: bool
    bucket: str  # measured occlusion bucket
    requested_bucket: str  # the bucket the sampler aimed for
    occlusion: float
    occlusion_view: float
    occlusion_path: float
    collision: bool  # any arm contact during the episode
    hard_collision: bool
    contact_unseen: bool  # the arm touched a branch the camera did not detect
    contact_steps: int
    steps: int
    time_s: float  # steps * control_dt
    energy: float  # J
    peak_torque: tuple[float, ...]  # J1..J6, N m
    position_error: float
    axis_error: float
    roll_error: float
    camera_valid: bool
    terminated: bool
    truncated: bool
    failure: str | None  # eval.episodes.FAILURE_REASONS; None on success
    policy_stats: dict[str, Any]
    cycle: CycleRecord | None  # None where the approach failed (or the cycle was not asked for)
    wall_s: float
    cycle_run: bool = False  # the cycle was asked for: the JSON has a `cycle` key (null on failure)
    #: living worlds only (None elsewhere, and no JSON key): N, largest arm-cladode normal force
    branch_force_peak: float | None = None
    fruit_contact: bool | None = None  # living worlds only: the arm touched the fruit body

    def to_json(self) -> dict[str, Any]:
        """The episode as results.json writes it (same keys, same order, NaN as null; the living
        keys, where present, after contact_steps)."""
        living = [k for k in LIVING_KEYS if getattr(self, k) is not None]
        skip = ("cycle_run", *LIVING_KEYS) + (() if self.cycle_run else ("cycle",))
        out = _fields_json(self, skip=skip)
        if not living:
            return out
        ordered: dict[str, Any] = {}
        for k, v in out.items():
            ordered[k] = v
            if k == "contact_steps":
                ordered.update({name: jsonable(getattr(self, name)) for name in living})
        return ordered

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> EpisodeRecord:
        """The episode from its results.json form."""
        kw = {f.name: d[f.name] for f in dataclasses.fields(cls) if f.name in d}
        kw["peak_torque"] = tuple(d["peak_torque"])
        kw["cycle"] = CycleRecord.from_json(d["cycle"]) if d.get("cycle") else None
        kw["cycle_run"] = "cycle" in d
        return cls(**kw)
