"""The host's telemetry log (CSV, one row per TELEMETRY) and its events (JSON lines), read back and
plotted to PNG (`python -m policies.deploy replay LOG --out PNG`)."""

from __future__ import annotations

import csv
import json
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from envs.jsonable import jsonable
from envs.robot import params as P
from policies.deploy import protocol as p

_JOINTS = [f"j{i + 1}" for i in range(P.N_JOINTS)]
LOG_COLUMNS = (
    ["host_time", "tick", "state", "fault_bits", "last_applied_seq", "queue_depth"]
    + [f"q_{j}" for j in _JOINTS] + [f"qd_{j}" for j in _JOINTS]
    + [f"tau_{j}" for j in _JOINTS] + [f"power_{j}" for j in _JOINTS]
    + ["segments_sent", "nacks", "clamps", "stops"]
)  # fmt: skip


def joint_list(mask: np.ndarray) -> list[str]:
    """Names (j1..j6) of the joints set in a mask."""
    return [_JOINTS[i] for i in np.flatnonzero(mask)]


class TelemetryLog:
    """Rows gathered by the link's reader thread, written to CSV by the run loop; events at close."""

    def __init__(self, path: str | Path | None) -> None:
        self.path = None if path is None else Path(path)
        self._rows: list[list[Any]] = []
        self._lock = threading.Lock()
        self._file: Any = None
        self._writer: Any = None

    def add(self, host_time: float, ticks: int, m: p.Telemetry, counters: Mapping[str, int]) -> None:
        """One TELEMETRY row (power = tau * qd, as the drive computes it) with the adapter's counters."""
        row = [round(host_time, 6), ticks, int(m.state), m.fault_bits, m.last_applied_seq, m.queue_depth,
               *m.q, *m.qd, *m.tau, *m.power, counters["segments_sent"], counters["nacks"], counters["clamps"],
               counters["stops"]]  # fmt: skip
        with self._lock:
            self._rows.append(row)

    def open(self) -> None:
        """Create the CSV (and its folder) with the header; nothing without a path."""
        if self.path is None or self._file is not None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("w", newline="")
        self._writer = csv.writer(self._file)
        self._writer.writerow(LOG_COLUMNS)

    def flush(self) -> None:
        """Write the rows gathered so far."""
        with self._lock:
            rows, self._rows = self._rows, []
        if self._writer is not None and rows:
            self._writer.writerows(rows)

    def close(self, events: list[dict[str, Any]]) -> None:
        """Flush, close, and write the events as JSON lines next to the CSV (LOG.events.jsonl)."""
        self.flush()
        if self._file is not None:
            self._file.close()
            self._file = None
            assert self.path is not None
            ev = self.path.with_suffix(".events.jsonl")
            ev.write_text("".join(json.dumps(jsonable(e)) + "\n" for e in events))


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
