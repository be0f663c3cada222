"""Host-side deployment adapter: a policy drives the real (or emulated) lower controller over the link.

Each control period (PickConfig.control_dt, counted on the controller's clock from its TELEMETRY
ticks, so the host keeps step with an MCU that runs faster or slower than the wall clock) the adapter

  1. takes the newest TELEMETRY (q, qd) at or after the period's tick;
  2. builds the observation with envs.observation.Observer over its own compiled scene model that
     holds only what the camera saw (qpos from telemetry, then mj_kinematics): the vector the
     environment builds, element for element;
  3. asks the policy for an action and updates the joint target exactly as the environment does,
     q_cmd = clip(q_cmd + clip(a, -1, 1) * action_step, joint limits);
  4. gates it: a non-finite action sends no segment and stops the arm; targets are clamped to the
     deployment's joint range; every clamp and refusal is logged;
  5. sends the target as a SEGMENT (IMMEDIATE, newest wins). The MCU plans the segment itself with
     the environment's motion law from its own setpoint (docs/protocol.md, SEGMENT), exactly as the
     environment's controller re-plans each step, so the host predicts nothing: a lost segment only
     delays the motion, and the next one that arrives carries the newest target.

Telemetry's last_applied_seq says which target the MCU runs (SentTargets): segments it never showed
before a newer one ran are counted unconfirmed. After any stop (STOP, the link's staleness guard, a
watchdog trip) the next segment starts the arm again from wherever the MCU's braking has got to; a
WATCHDOG fault (a link that went quiet for a moment) is cleared by the adapter up to
`watchdog_recoveries` times; an e-stop, a drive fault or an INTERNAL fault ends the run.

Policies see the adapter as their RobotView (policies.base): camera_target, q_cmd, step_size, q, qd and
seen_layout(), like DragonFruitPickEnv. Targets come from a JSON file (the emulator's twin file is
one), or from a pose on the command line; without joint goal in the source the IK solution closest to
the arm's configuration is used (envs.robot.kinematics.solve_ik).

Telemetry is logged as CSV (one row per TELEMETRY: host time, controller tick, state, faults,
last_applied_seq, queue depth, q, qd, tau, power per joint, the adapter's counters); events (clamps,
NACKs, stops, recoveries) as JSON lines next to it. `replay` plots a log to PNG.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import threading
import time
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import mujoco
import numpy as np

from envs.jsonable import jsonable as _jsonable
from envs.config import PickConfig
from envs.observation import Observer, Target, pose_errors
from envs.robot import kinematics as K
from envs.robot import params as P
from envs.robot.model import joint_ids
from envs.scene.orchard import Branch, Fruit, Layout, SceneHandles, load_scene_model
from envs.scene.sampler import BASE
from policies.deploy import protocol as p
from policies.deploy.link import Link, LinkError, TelemetrySample

log = logging.getLogger(__name__)


N = P.N_JOINTS
TARGET_FORMAT = "dragonpick-target/1"
#: Row of the stakes and cable when a target file gives no layout (x of the row frame in the MJCF).
DEFAULT_ROW_X = -1.2
#: Telemetry faults that end a run (the adapter clears WATCHDOG itself, ESTOP needs a person).
FATAL_FAULTS = p.DRIVE_FAULTS | p.Fault.INTERNAL
LATCHED = p.LATCHED_FAULTS
_JOINTS = [f"j{i + 1}" for i in range(N)]
LOG_COLUMNS = (
    ["host_time", "tick", "state", "fault_bits", "last_applied_seq", "queue_depth"]
    + [f"q_{j}" for j in _JOINTS] + [f"qd_{j}" for j in _JOINTS]
    + [f"tau_{j}" for j in _JOINTS] + [f"power_{j}" for j in _JOINTS]
    + ["segments_sent", "nacks", "clamps", "stops"]
)  # fmt: skip


class AdapterError(RuntimeError):
    """The deployment cannot go on (policy failure, MCU fault, e-stop, no telemetry)."""


class TargetError(ValueError):
    """A target source that cannot be read or whose pose the arm cannot reach."""


# --- target file format -----------------------------------------------------------------------------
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


def target_info(d: dict, q_ref: np.ndarray, source: str) -> TargetInfo:
    """A TargetInfo from a target-file object (see FileTarget)."""
    if not isinstance(d, dict):
        raise TargetError(f"{source}: expected a JSON object")
    t = target_from_dict(d.get("target", d), f"{source}: target")
    if t.q is None:
        t = Target(t.point, t.approach, t.roll_ref, ik_goal(t, q_ref))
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
        return target_info(self.data, q_ref, self.source)


class PoseTarget:
    """A cut pose given directly (CLI: "x y z ax ay az roll_deg", metres and degrees)."""

    def __init__(self, point, approach, roll_deg: float = 0.0, q=None) -> None:
        d = {"point": list(np.asarray(point, float)), "approach": list(np.asarray(approach, float)), "roll_deg": roll_deg}
        if q is not None:
            d["q"] = list(np.asarray(q, float))
        self.data = d

    @classmethod
    def parse(cls, text: str) -> PoseTarget:
        parts = text.replace(",", " ").split()
        try:
            vals = [float(x) for x in parts]
        except ValueError:
            raise TargetError(f"--target {text!r}: expected 7 numbers 'x y z ax ay az roll_deg'") from None
        if len(vals) != 7 or not all(math.isfinite(v) for v in vals):
            raise TargetError(f"--target {text!r}: expected 7 finite numbers 'x y z ax ay az roll_deg', got {len(vals)}")
        return cls(vals[:3], vals[3:6], vals[6])

    def get(self, q_ref: np.ndarray) -> TargetInfo:
        return target_info({"target": self.data}, q_ref, "command line")


# --- configuration ---------------------------------------------------------------------------------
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

    def validate(self) -> AdapterConfig:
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
        if self.connect_tries < 1 or self.watchdog_recoveries < 0:
            raise ValueError("connect_tries must be >= 1 and watchdog_recoveries >= 0")
        return self

    def limits(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        g = lambda v, d: np.asarray(v if v is not None else d, float)  # noqa: E731
        return g(self.q_min, P.JOINT_LOWER), g(self.q_max, P.JOINT_UPPER), g(self.v_max, P.V_MAX), g(self.a_max, P.A_MAX)


# --- gate -----------------------------------------------------------------------------------------
class Gate:
    """The host's last check before the wire: finite actions and targets inside the joint range sent
    in CONFIG (the MCU plans the motion and checks its path, speeds and accelerations itself)."""

    def __init__(self, q_min: np.ndarray, q_max: np.ndarray) -> None:
        self.q_min, self.q_max = q_min, q_max

    @staticmethod
    def finite_action(a: Any) -> np.ndarray | None:
        """The action as a float (6,) array, or None when it is not 6 finite numbers."""
        try:
            arr = np.asarray(a, dtype=float)
        except (TypeError, ValueError):
            return None
        if arr.shape != (N,) or not np.all(np.isfinite(arr)):
            return None
        return arr

    def clamp_target(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(q clipped to [q_min, q_max], mask of the joints clipped)."""
        out = np.clip(q, self.q_min, self.q_max)
        return out, out != q


# --- the controller's clock, seen from the host -------------------------------------------------------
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
        return self._ticks

    def span(self) -> float:
        """Host seconds covered by the samples (the rate is trusted from CALIBRATION_SPAN on)."""
        with self._lock:
            return self._samples[-1][0] - self._samples[0][0] if len(self._samples) >= 2 else 0.0

    def rate(self) -> float:
        with self._lock:
            s = np.array(self._samples) if len(self._samples) >= 3 else None
        if s is None or s[-1, 0] - s[0, 0] < 0.1:
            return 1.0 if s is None or s[-1, 0] - s[0, 0] <= 0 else float(np.clip((s[-1, 1] - s[0, 1]) / (s[-1, 0] - s[0, 0]), 0.01, 100))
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


# --- what the MCU runs, from what the host sent and what telemetry confirms ----------------------------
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


# --- the adapter ----------------------------------------------------------------------------------
class Adapter:
    """Runs a policy against the lower controller over a Link (see module docstring).

    target_source: an object with get(q_ref) -> TargetInfo (FileTarget, DictTarget, PoseTarget)."""

    def __init__(self, link: Link, policy: Any, target_source: Any, config: AdapterConfig | None = None) -> None:
        self.link, self.policy, self.source = link, policy, target_source
        self.config = cfg = (config or AdapterConfig()).validate()
        self.pick = cfg.pick
        self.q_min, self.q_max, self.v_max, self.a_max = cfg.limits()
        self.gate = Gate(self.q_min, self.q_max)
        self.clock = McuClock(link.tick)
        self.targets = SentTargets()
        self._step_size = np.asarray(self.pick.action_step, float)
        self.max_steps = int(math.ceil((cfg.max_time or self.pick.max_steps * self.pick.control_dt) / self.pick.control_dt - 1e-9))
        self.ctrl_ticks = int(round(self.pick.control_dt / link.tick))
        self.tel_ticks = max(1, int(round(link.telemetry_period / link.tick)))
        self.counters: Counter[str] = Counter()
        self.events: list[dict[str, Any]] = []
        self.policy_times: list[float] = []
        self.obs_times: list[float] = []
        self.info: TargetInfo | None = None
        self._q = np.zeros(N)
        self._qd = np.zeros(N)
        self._q_cmd = np.zeros(N)
        self.steps = 0
        self.latency = 0.0  # wall s, host -> MCU -> host (from the acknowledged requests)
        self.stop_event = threading.Event()
        self._cond = threading.Condition()
        self._latest: TelemetrySample | None = None
        self._latest_ticks = -1
        self._t0 = time.monotonic()
        self._rows: list[list[Any]] = []
        self._log_file = None
        self._log_writer = None
        self._nacks_seen: set[int] = set()
        self._stops_seen = 0
        self._recoveries = 0
        self._mcu_stopping = False
        self._observer: Observer | None = None
        self._chain = link.on_telemetry
        link.on_telemetry = self._on_telemetry

    # --- RobotView -------------------------------------------------------------------------------
    @property
    def camera_target(self) -> Target:
        if self.info is None:
            raise AdapterError("no target yet: the camera target is read when the run starts")
        return self.info.target

    @property
    def q_cmd(self) -> np.ndarray:
        return self._q_cmd

    @property
    def step_size(self) -> np.ndarray:
        return self._step_size

    @property
    def q(self) -> np.ndarray:
        return self._q.copy()

    @property
    def qd(self) -> np.ndarray:
        return self._qd.copy()

    def seen_layout(self) -> Layout:
        if self.info is None:
            raise AdapterError("no target yet")
        return self.info.layout

    # --- telemetry ---------------------------------------------------------------------------------
    def _on_telemetry(self, sample: TelemetrySample) -> None:
        ticks = self.clock.observe(sample.msg.tick, sample.t)
        m = sample.msg
        c = self.counters
        row = [round(sample.t - self._t0, 6), ticks, int(m.state), m.fault_bits, m.last_applied_seq, m.queue_depth,
               *m.q, *m.qd, *m.tau, *m.power, c["segments_sent"], c["nacks"], c["clamps"], c["stops"]]  # fmt: skip
        with self._cond:
            self._latest = sample
            self._latest_ticks = ticks
            self._rows.append(row)
            self._cond.notify_all()
        if self._chain is not None:
            self._chain(sample)

    def _event(self, kind: str, **data: Any) -> None:
        ev = {"host_time": round(time.monotonic() - self._t0, 6), "mcu_time": round(self.clock.ticks * self.link.tick, 4), "step": self.steps, "kind": kind, **data}
        self.events.append(ev)
        self.counters[kind] += 1
        if kind.endswith("clamp"):
            self.counters["clamps"] += 1
        log.info("%s %s", kind, data)

    def _open_log(self) -> None:
        path = self.config.log_path
        if path is None or self._log_file is not None:
            return
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._log_file = path.open("w", newline="")
        self._log_writer = csv.writer(self._log_file)
        self._log_writer.writerow(LOG_COLUMNS)

    def _flush_log(self) -> None:
        with self._cond:
            rows, self._rows = self._rows, []
        if self._log_writer is not None and rows:
            self._log_writer.writerows(rows)

    def _close_log(self) -> None:
        self._flush_log()
        if self._log_file is not None:
            self._log_file.close()
            self._log_file = None
            ev = Path(self.config.log_path).with_suffix(".events.jsonl")
            ev.write_text("".join(json.dumps(_jsonable(e)) + "\n" for e in self.events))

    def _period_due(self, tick: int) -> bool:
        """The control period starting at `tick` is due: its TELEMETRY is here, or it is overdue by a
        telemetry period on the controller's clock (that report was lost)."""
        if self._latest_ticks >= tick:
            return True
        if self.clock.span() < McuClock.CALIBRATION_SPAN:
            return False
        grace = self.link.telemetry_period + 0.01
        return self.clock.now() >= tick * self.link.tick + grace

    def _wait(self, cond: Callable[[TelemetrySample], bool], timeout: float, what: str, poll: float = 0.05) -> TelemetrySample:
        """Block until the newest TELEMETRY satisfies cond; AdapterError/LinkError on trouble."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                if self.link.error is not None:
                    raise self.link.error
                s = self._latest
                if s is not None and cond(s):
                    return s
                now = time.monotonic()
                if self.stop_event.is_set():
                    raise _Stopped()
                if s is not None and now - s.t > self.config.no_telemetry_timeout:
                    raise AdapterError(f"no telemetry for {now - s.t:.1f} s on {self.link.url!r}")
                if now >= deadline:
                    raise AdapterError(f"timed out after {timeout:.1f} s waiting for {what}")
                self._cond.wait(min(poll, deadline - now))

    # --- session ---------------------------------------------------------------------------------
    def connect(self) -> None:
        """HANDSHAKE and CONFIG, retried as a whole (a lossy line may eat all 5 tries of one)."""
        cfg = p.Config(self.v_max, self.a_max, self.q_min, self.q_max)
        last: LinkError | None = None
        for _ in range(self.config.connect_tries):
            try:
                t0 = time.monotonic()
                self.link.handshake()
                t1 = time.monotonic()
                self.link.configure(cfg)
                t2 = time.monotonic()
                self.latency = min(t1 - t0, t2 - t1, 0.1)
                return
            except LinkError as e:
                if self.link.error is not None:
                    raise
                last = e
                self._event("connect_retry", error=str(e))
        assert last is not None
        raise last

    def _setup_observer(self, layout: Layout) -> None:
        """The seen scene in the adapter's own model (compiled once, then only moved)."""
        if self._observer is None:
            model = load_scene_model(self.pick.physics_dt)
            self._model, self._data = model, mujoco.MjData(model)
            self._handles = SceneHandles(model)
            self._qadr, _ = joint_ids(model)
            self._observer = Observer(model, self._data, self._handles)
        handles = self._handles
        if len(layout.branches) > len(handles.branch_mocap):
            raise TargetError(f"the target's layout has {len(layout.branches)} branches, the model holds {len(handles.branch_mocap)}")
        handles.apply(self._data, layout)
        self._visible = handles.branch_geoms[: len(layout.branches)].ravel().astype(int)

    def observe(self) -> np.ndarray:
        """The environment's observation vector for the current telemetry and target."""
        assert self._observer is not None and self.info is not None
        self._data.qpos[self._qadr] = self._q
        mujoco.mj_kinematics(self._model, self._data)
        time_left = max(0.0, 1.0 - self.steps / self.pick.max_steps)
        i = self.info
        return self._observer.build(self._q, self._qd, self._q_cmd, i.target, i.valid, i.age, self._visible, time_left)

    def run(self, until: Callable[[], bool] | None = None) -> dict[str, Any]:
        """Connect, read the target, then one policy step per control period until max_time, until()
        or stop_event. On any failure the arm is stopped before the error is raised."""
        self._open_log()
        t_start = time.monotonic()
        ended = "max_time"
        try:
            self.connect()
            self._wait(lambda s: True, self.config.start_timeout, "the first telemetry")
            s = self._wait_start()
            self.begin(s)
            # the grid starts at a report that arrives while the host is idle (so, read on time)
            self._wait(lambda s, t=self._latest_ticks: self._latest_ticks > t, self.config.no_telemetry_timeout, "telemetry")
            next_tick = self._latest_ticks + 1
            first = True
            bar = _progress(self.max_steps, self.config.progress)
            while self.steps < self.max_steps:
                if until is not None and until():
                    ended = "until"
                    break
                s = self._wait(lambda s, t=next_tick: self._period_due(t), self.config.no_telemetry_timeout + 1, "telemetry", poll=0.002)
                ticks = self._latest_ticks
                if ticks < next_tick:
                    self.counters["late_telemetry_steps"] += 1  # its report was lost: act on the newest
                self.step(s)
                bar.update(1)
                if first:
                    next_tick, first = ticks, False
                next_tick += self.ctrl_ticks
                # a step that came late (the host stalled, reports were lost) does not make the next
                # ones come early: periods already past by a telemetry period are skipped
                now = max(self._latest_ticks, int(self.clock.now() / self.link.tick))
                while next_tick + self.tel_ticks <= now:
                    next_tick += self.ctrl_ticks
                    self.counters["periods_missed"] += 1
                self._flush_log()
            bar.close()
            if ended == "max_time" and self.config.settle:
                try:
                    s = self._wait(lambda s: s.msg.state != p.McuState.MOVING and self._at_rest(s), self.config.settle_timeout, "the arm to settle")
                    self._take(s)
                except AdapterError as e:
                    self._event("settle_timeout", error=str(e))
        except _Stopped:
            ended = "stopped"
            self._safe_stop()
        except BaseException:
            self._safe_stop()
            raise
        finally:
            self._close_log()
        return self.summary(ended, time.monotonic() - t_start)

    def begin(self, s: TelemetrySample) -> None:
        """Start an episode from TELEMETRY of the arm at rest: read the target (IK from there when
        the source has no joint goal), build the seen scene, reset the policy."""
        self._take(s)
        self.info = self.source.get(self._q)
        self._setup_observer(self.info.layout)
        self._q_cmd = np.clip(self._q.copy(), self.q_min, self.q_max)
        self._stops_seen = self.link.stats["stop_sent"]
        self.steps = 0
        try:
            self.policy.reset(self)
        except Exception as e:  # noqa: BLE001
            raise AdapterError(f"policy {getattr(self.policy, 'name', '?')} failed in reset: {type(e).__name__}: {e}") from e
        # warm up what the first period runs (first calls are slow), so that it starts on time
        self.observe()
        p.encode(p.SegmentCmd.to(self._q_cmd), 1)

    def _safe_stop(self) -> None:
        if self.link.error is None:
            try:
                self.link.stop()
                self.counters["stops"] += 1
            except LinkError:
                pass

    def _take(self, s: TelemetrySample) -> None:
        self._q = np.asarray(s.msg.q, float)
        self._qd = np.asarray(s.msg.qd, float)

    def _at_rest(self, s: TelemetrySample) -> bool:
        m = s.msg
        return m.state == p.McuState.IDLE and float(np.max(np.abs(m.qd))) < self.config.rest_speed

    # --- one control period -----------------------------------------------------------------------
    def step(self, s: TelemetrySample) -> None:
        self._take(s)
        self._supervise(s)
        t0 = time.perf_counter()
        obs = self.observe()
        t1 = time.perf_counter()
        try:
            action = self.policy.act(obs)
        except Exception as e:  # noqa: BLE001
            raise AdapterError(f"policy {getattr(self.policy, 'name', '?')} failed: {type(e).__name__}: {e}") from e
        t2 = time.perf_counter()
        self.obs_times.append(t1 - t0)
        self.policy_times.append(t2 - t1)
        self.steps += 1
        a = self.gate.finite_action(action)
        if a is None:
            self._event("nonfinite_action", action=_jsonable(np.asarray(action, dtype=object).tolist()) if _listable(action) else repr(action))
            self._command_stop("non-finite action")
            return
        a_c = np.clip(a, -1.0, 1.0)
        if np.any(a_c != a):
            self._event("action_clamp", joints=_joint_list(a_c != a), action=a.tolist())
        raw = self._q_cmd + a_c * self._step_size
        q_env = np.clip(raw, P.JOINT_LOWER, P.JOINT_UPPER)  # the environment's update
        target, clipped = self.gate.clamp_target(q_env)
        clipped |= q_env != raw
        if np.any(clipped):
            self._event("position_clamp", joints=_joint_list(clipped), requested=raw[clipped].tolist(), sent=target[clipped].tolist())
        self._q_cmd = target
        self._send_toward(target, s)

    def _recover(self, s: TelemetrySample) -> bool:
        """E-stop and drive faults end the run; a WATCHDOG fault at rest (the link went quiet for a
        moment) is cleared, up to watchdog_recoveries times. True if a CLEAR was sent."""
        m = s.msg
        faults = p.Fault(m.fault_bits & 0xFFFF)
        if faults & p.Fault.ESTOP or m.state == p.McuState.ESTOPPED:
            raise AdapterError("the lower controller is e-stopped: CLEAR it by hand before a new run")
        if faults & FATAL_FAULTS:
            raise AdapterError(f"lower controller fault {p.fault_names(faults & FATAL_FAULTS)}: arm stopped")
        if not (faults & p.Fault.WATCHDOG and m.state == p.McuState.FAULT):
            return False
        if self._recoveries >= self.config.watchdog_recoveries:
            raise AdapterError(f"watchdog fault {self._recoveries + 1} times: the link keeps going quiet")
        self._recoveries += 1
        self._event("watchdog_clear", n=self._recoveries)
        try:
            self.link.clear()
        except LinkError as e:
            if self.link.error is not None:
                raise
            self._event("clear_failed", error=str(e))  # tried again with the next report
        return True

    def _wait_start(self) -> TelemetrySample:
        """The arm at rest (recovering a watchdog fault from a slow start) and the clock calibrated."""
        deadline = time.monotonic() + self.config.start_timeout
        while True:
            s = self._wait(lambda s, t=self._latest_ticks: self._latest_ticks > t, self.config.no_telemetry_timeout + 1, "telemetry")
            if self._at_rest(s) and self.clock.span() >= McuClock.CALIBRATION_SPAN:
                return s
            self._recover(s)
            if time.monotonic() > deadline:
                m = s.msg
                raise AdapterError(
                    f"timed out after {self.config.start_timeout:.1f} s waiting for the arm to be at rest "
                    f"(state {p.McuState(m.state).name}, faults {p.fault_names(m.fault_bits)}, "
                    f"max |qd| {float(np.max(np.abs(m.qd))):.3g})"
                )

    def _supervise(self, s: TelemetrySample) -> None:
        """React to what TELEMETRY and the link say: stops, faults, NACKs, which target runs."""
        m = s.msg
        faults = p.Fault(m.fault_bits & 0xFFFF)
        stops = self.link.stats["stop_sent"]
        if stops != self._stops_seen:
            self._stops_seen = stops
            self._event("link_stop", reason="the link sent STOP (stale telemetry)")
        stopping = m.state == p.McuState.STOPPING or bool(faults & LATCHED)
        if stopping and not self._mcu_stopping:
            self._event("mcu_stopping", state=p.McuState(m.state).name, faults=p.fault_names(faults))
        self._mcu_stopping = stopping
        self._recover(s)
        for f in list(self.link.nacks):
            nack = f.msg
            if f.seq in self._nacks_seen or not isinstance(nack, p.Nack):
                continue
            self._nacks_seen.add(f.seq)
            if nack.ack_type == p.MsgType.SEGMENT and self.targets.reject(nack.ack_seq):
                self.counters["nacks"] += 1
                self._event("nack", seq=nack.ack_seq, reason=nack.reason.name)
        self.targets.confirm(m.last_applied_seq)
        self.counters["segments_unconfirmed"] = self.targets.unconfirmed

    def _command_stop(self, why: str) -> None:
        self._event("stop", reason=why)
        self._safe_stop()

    def _send_toward(self, target: np.ndarray, s: TelemetrySample) -> None:
        """Send the target; the MCU plans the segment to it from its own setpoint."""
        cmd = p.SegmentCmd.to(target)
        try:
            seq = self.link.send_segment(cmd)
        except LinkError:
            if self.link.error is not None:
                raise
            self.counters["stale_skips"] += 1  # telemetry stale: the link is stopping the arm
            return
        self.targets.record(seq, np.asarray(cmd.q1, float))
        self.counters["segments_sent"] += 1

    # --- results ---------------------------------------------------------------------------------------
    def estimate_errors(self) -> dict[str, float] | None:
        """Pose errors of the measured TCP against the camera's target (what the host can know)."""
        if self.info is None:
            return None
        pos, axis, roll = pose_errors(K.fk_unchecked(self._q), self.info.target)
        return {"position": pos, "axis": axis, "roll": roll}

    def summary(self, ended: str = "", wall: float = 0.0) -> dict[str, Any]:
        pt = np.array(self.policy_times) if self.policy_times else np.zeros(1)
        ot = np.array(self.obs_times) if self.obs_times else np.zeros(1)
        err = self.estimate_errors()
        pk = self.pick
        reached = err is not None and err["position"] <= pk.position_tolerance and err["axis"] <= pk.axis_tolerance and err["roll"] <= pk.roll_tolerance
        return {
            "policy": getattr(self.policy, "name", type(self.policy).__name__),
            "ended": ended,
            "steps": self.steps,
            "wall_s": wall,
            "mcu_time_s": self.clock.ticks * self.link.tick,
            "clock_rate": self.clock.rate(),
            "latency_s": self.latency,
            "counters": dict(self.counters),
            "events": dict(Counter(e["kind"] for e in self.events)),
            "policy_time_ms": {"mean": float(pt.mean() * 1e3), "p95": float(np.percentile(pt, 95) * 1e3), "max": float(pt.max() * 1e3)},
            "obs_time_ms": {"mean": float(ot.mean() * 1e3), "p95": float(np.percentile(ot, 95) * 1e3)},
            "final_q": self._q.tolist(),
            "q_cmd": self._q_cmd.tolist(),
            "target_source": self.info.source if self.info else None,
            "camera_target": target_to_dict(self.info.target) if self.info else None,
            "estimated_errors": err,
            "estimated_reached": bool(reached),
            "link": {"stats": dict(self.link.stats), "decoder": dict(self.link.decoder.stats)},
            "log": str(self.config.log_path) if self.config.log_path else None,
        }


class _Stopped(Exception):
    """stop_event was set while waiting."""


def _progress(total: int, enabled: bool):
    if enabled:
        try:
            from tqdm import tqdm

            return tqdm(total=total, desc="deploy", unit="step", leave=False)
        except ImportError:
            pass
    return _NoBar()


class _NoBar:
    def update(self, n: int) -> None:
        pass

    def close(self) -> None:
        pass


def _joint_list(mask: np.ndarray) -> list[str]:
    return [_JOINTS[i] for i in np.flatnonzero(mask)]


def _listable(x: Any) -> bool:
    try:
        np.asarray(x, dtype=object).tolist()
        return True
    except Exception:  # noqa: BLE001
        return False


# --- replay ------------------------------------------------------------------------------------------
def read_log(path: str | Path) -> dict[str, np.ndarray]:
    """A telemetry CSV log as columns (float arrays)."""
    path = Path(path)
    try:
        with path.open(newline="") as f:
            rows = list(csv.reader(f))
    except FileNotFoundError:
        raise ValueError(f"log not found: {path}") from None
    if not rows or rows[0][:2] != LOG_COLUMNS[:2]:
        raise ValueError(f"{path}: not a telemetry log (expected the header {LOG_COLUMNS[:3]}...)")
    header, body = rows[0], rows[1:]
    try:
        data = np.array([[float(x) for x in r] for r in body if r], dtype=float).reshape(-1, len(header))
    except ValueError as e:
        raise ValueError(f"{path}: malformed row: {e}") from None
    return {h: data[:, i] for i, h in enumerate(header)}


def replay(log_path: str | Path, out: str | Path) -> Path:
    """Plot a telemetry log (q, qd, torque, power per joint over controller time) to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = read_log(log_path)
    if len(cols["tick"]) == 0:
        raise ValueError(f"{log_path}: the log holds no telemetry")
    t = (cols["tick"] - cols["tick"][0]) * p.DEFAULT_TICK
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True)
    for ax, (key, label) in zip(axes, (("q", "position [rad; J2 m]"), ("qd", "velocity [rad/s; J2 m/s]"),
                                        ("tau", "torque [N m; J2 N/10]"), ("power", "power [W]"))):  # fmt: skip
        for j in _JOINTS:
            y = cols[f"{key}_{j}"] / (10.0 if key == "tau" and j == "j2" else 1.0)
            ax.plot(t, y, lw=1, label=j)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=6, fontsize=8, loc="upper right")
    events = Path(log_path).with_suffix(".events.jsonl")
    if events.exists():
        colors = {"nack": "tab:red", "stop": "black", "position_clamp": "tab:orange", "watchdog_clear": "tab:purple",
                  "link_stop": "tab:brown", "nonfinite_action": "black"}  # fmt: skip
        t_host = cols["host_time"]
        for line in events.read_text().splitlines():
            ev = json.loads(line)
            c = colors.get(ev.get("kind"))
            if c is None:
                continue
            x = float(np.interp(ev["host_time"], t_host, t)) if len(t_host) > 1 else 0.0
            for ax in axes:
                ax.axvline(x, color=c, lw=0.6, alpha=0.5)
    faults = cols["fault_bits"].astype(int) & ~int(p.Fault.NOT_CONFIGURED)
    if np.any(faults):
        for ax in axes:
            ax.fill_between(t, 0, 1, where=faults > 0, transform=ax.get_xaxis_transform(), color="red", alpha=0.08)
    axes[-1].set_xlabel("controller time [s]")
    fig.suptitle(f"telemetry {Path(log_path).name}: {len(t)} samples")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return out
