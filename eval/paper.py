"""Reproductions of the paper's results (Lou et al. 2024): Table 3 FK, the Eq. 20 workspace, static
torques and the trajectory-planning experiment of Sec. 6.2-6.4, side by side with the paper's numbers.

    .venv/bin/python -m eval.paper [--out docs/reports] [--samples 1000000] [--cut-frame docs/cut_frame.png]

Writes paper.md, paper.json, workspace.png, fig8_j4.png, fig9_p3.png into --out and prints a summary.
Everything is computed in SI units; millimetres and degrees appear only in the report.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import dataclass, field
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from tqdm import tqdm  # noqa: E402

from envs.robot import dynamics as D  # noqa: E402
from envs.robot import kinematics as K  # noqa: E402
from envs.robot import model as M  # noqa: E402
from envs.robot import params as P  # noqa: E402
from envs.robot import workspace as W  # noqa: E402
from envs.robot.controller import LowerController  # noqa: E402

DEG, MM = P.DEG, P.MM

# --- the experiment ----------------------------------------------------------------------------
STAGES = (
    ("p1", "pre-picking -> picking", P.Q_PRE_PICK, P.Q_PICK),
    ("p2", "picking -> placement", P.Q_PICK, P.Q_PLACE),
    ("p3", "placement -> pre-picking", P.Q_PLACE, P.Q_PRE_PICK),
)
#: Planned runs continue this long after the segment ends (the servo settles).
PLANNED_SETTLE = 0.5
#: Unplanned (step) runs last this long; the stage time is when the arm has settled.
STEP_RUN = 3.0
#: "Arrived": every revolute joint within 1 deg of the target, the lift within 1 mm.
ARRIVE_TOL = np.where(P.PRISMATIC, 1 * MM, 1 * DEG)
ARM = slice(2, 6)  # J3..J6, the joints of Sec. 6.2


# --- Table 3 -----------------------------------------------------------------------------------


def _q_report(q: np.ndarray) -> list[float]:
    """Joint vector in the report's units: deg, J2 in mm."""
    return [float(x / MM if p else x / DEG) for x, p in zip(q, P.PRISMATIC)]


def table3_rows() -> list[dict]:
    """Model FK of the Table 3 joint positions beside the printed Cartesian positions (mm).

    The placement row is given twice: as printed (z = +0.0137 m) and sign-fixed (z = -0.0137 m).
    """
    rows = [
        ("pre-picking", P.Q_PRE_PICK, P.P_PRE_PICK),
        ("picking", P.Q_PICK, P.P_PICK),
        ("placement (as printed)", P.Q_PLACE, P.P_PLACE),
        ("placement (z sign fixed)", P.Q_PLACE, P.P_PLACE_SIGN_FIXED),
    ]
    out = []
    for name, q, paper in rows:
        model = K.fk(q)[:3, 3]
        res = model - paper
        out.append(
            {
                "pose": name,
                "q": _q_report(q),
                "paper_mm": (paper / MM).tolist(),
                "model_mm": (model / MM).tolist(),
                "residual_mm": (res / MM).tolist(),
                "error_mm": float(np.linalg.norm(res) / MM),
            }
        )
    return out


def picking_fit(step: float = 0.01 * DEG, span: float = 10 * DEG) -> dict:
    """The J5 value (others as printed) whose FK comes closest to the printed picking position, and
    the arm-plane height the printed position needs against what l2 sin(J4) gives."""
    j5 = P.Q_PICK[4] + np.arange(-span, span + step / 2, step)
    q = np.repeat(P.Q_PICK[None], len(j5), axis=0)
    q[:, 4] = j5
    err = np.linalg.norm(K.fk(q)[:, :3, 3] - P.P_PICK, axis=1)
    k = int(np.argmin(err))
    dd = P.Q_PICK[1]
    height_needed = float(np.hypot(P.P_PICK[1], P.P_PICK[2] - dd - P.D1))
    return {
        "best_j5_deg": float(j5[k] / DEG),
        "best_error_mm": float(err[k] / MM),
        "printed_j5_deg": float(P.Q_PICK[4] / DEG),
        "plane_height_needed_mm": height_needed / MM,
        "plane_height_model_mm": float(P.L2 * np.sin(P.Q_PICK[3]) / MM),
        "plane_roll_needed_deg": float(np.degrees(np.arctan2(P.P_PICK[1], P.P_PICK[2] - dd - P.D1))),
        "l2_needed_mm": float(height_needed / np.sin(P.Q_PICK[3]) / MM),
    }


# --- Eq. 20 workspace --------------------------------------------------------------------------


@dataclass
class WorkspaceReport:
    """Monte Carlo bounds at n samples [m] beside the analytic reach and the paper's (mm in to_json)."""

    n: int
    seed: int
    bounds: dict[str, tuple[float, float]]
    analytic: dict[str, tuple[float, float]]
    points: np.ndarray = field(repr=False)

    def to_json(self) -> dict:
        """The report for JSON in mm: the Monte Carlo bounds, the analytic reach, the paper's, and z
        above the ground (the points left out)."""
        mm = lambda b: {k: [v[0] / MM, v[1] / MM] for k, v in b.items()}  # noqa: E731
        return {
            "n": self.n,
            "seed": self.seed,
            "bounds_mm": mm(self.bounds),
            "analytic_mm": mm(self.analytic),
            "paper_mm": {k: list(v) for k, v in P.PAPER_WORKSPACE_MM.items()},
            "z_above_ground_mm": [
                (self.bounds["z"][0] + P.BASE_HEIGHT) / MM,
                (self.bounds["z"][1] + P.BASE_HEIGHT) / MM,
            ],
        }


def workspace_report(n: int, seed: int = 0) -> WorkspaceReport:
    """Eq. 20 with n samples: TCP bounds in the base frame (z = 0 at the base, 0.58 m above ground)."""
    pts = W.sample_workspace(n, seed=seed)
    return WorkspaceReport(int(n), int(seed), W.bounds(pts), W.analytic_bounds(), pts)


# --- statics and Table 2 -----------------------------------------------------------------------


def gravity_table() -> list[dict]:
    """Static holding torques at the three Table 3 poses [N m; N for the lift J2]."""
    return [
        {"pose": name, "q": _q_report(q), "tau": D.gravity_torque(q).tolist()}
        for name, q in (("pre-picking", P.Q_PRE_PICK), ("picking", P.Q_PICK), ("placement", P.Q_PLACE))
    ]


def inertia_reading() -> list[dict]:
    """Table 2 read as point masses about a far CAD origin: I_xx ~ m z^2, I_zz ~ m x^2, I_xz ~ m x z.

    For each link: the distances |x| (along the arm) and z (height) they imply, the I_xz that such
    a point mass would have, the mid-length of the link if l1 = 244 mm (Table 1) or 272 mm (Table 3),
    and the physical checks of the printed tensor (eigenvalues, triangle margin)."""
    l11, l2, l31, l32 = P.L11, P.L2, P.L31, P.L32
    mids = {}
    for l1 in (P.L11 + P.L12, P.L1):
        mids[l1] = [0.0, l11 / 2, (l11 + l1) / 2, l1 + l2 / 2, l1 + l2 + l31 / 2, l1 + l2 + l31 + l32 / 2]
    out = []
    for i in range(6):
        m, inertia = float(P.LINK_MASS[i]), P.LINK_INERTIA_TABLE2[i]
        x, z = np.sqrt(inertia[2, 2] / m), np.sqrt(inertia[0, 0] / m)
        ev = np.linalg.eigvalsh(inertia)
        out.append(
            {
                "link": i + 1,
                "mass": m,
                "Ixx": float(inertia[0, 0]),
                "Iyy": float(inertia[1, 1]),
                "Izz": float(inertia[2, 2]),
                "Ixz": float(inertia[0, 2]),
                "x_along_arm": float(x),
                "z_height": float(z),
                "Ixz_point_mass": float(m * x * z),
                "Iyy_minus_Ixx_plus_Izz": float(inertia[1, 1] - inertia[0, 0] - inertia[2, 2]),
                "mid_l1_244": None if i == 0 else float(mids[P.L11 + P.L12][i]),  # the column: no arm length
                "mid_l1_272": None if i == 0 else float(mids[P.L1][i]),
                "eigenvalues": ev.tolist(),
                "triangle_margin": float(ev[0] + ev[1] - ev[2]),
            }
        )
    return out


# --- the trajectory-planning experiment (Sec. 6.2-6.4) -----------------------------------------


@dataclass
class StageRun:
    """One stage in one mode: the per-physics-step record and the numbers of Sec. 6.2-6.3."""

    stage: str
    mode: str  # "planned" or "unplanned"
    duration: float  # planned: segment duration; unplanned: time until settled [s]
    settle_time: float  # time after which every joint stays within ARRIVE_TOL [s]
    j4_peak_torque: float  # [N m], over the whole run
    mean_power: np.ndarray  # mean |tau qd| per joint over the motion time [W]
    energy: np.ndarray  # integral |tau qd| dt per joint over the motion time [J]
    peak_torque: np.ndarray  # per joint over the whole run
    trace: dict[str, np.ndarray] = field(repr=False)

    def to_json(self) -> dict:
        """The stage's numbers for JSON, units in the keys (the trace left out)."""
        return {
            "stage": self.stage,
            "mode": self.mode,
            "duration_s": self.duration,
            "settle_time_s": self.settle_time,
            "j4_peak_torque_Nm": self.j4_peak_torque,
            "mean_power_W": self.mean_power.tolist(),
            "energy_J": self.energy.tolist(),
            "peak_torque": self.peak_torque.tolist(),
        }


def settle_time(t: np.ndarray, q: np.ndarray, q_target: np.ndarray, tol: np.ndarray = ARRIVE_TOL) -> float:
    """First recorded time after which every joint stays within tol of q_target (inf if never)."""
    inside = np.all(np.abs(q - q_target) <= tol, axis=1)
    if not inside[-1]:
        return float("inf")
    out = np.flatnonzero(~inside)
    return 0.0 if len(out) == 0 else float(t[out[-1] + 1])


def run_stage(model: mujoco.MjModel, q0: np.ndarray, q1: np.ndarray, planned: bool, name: str = "") -> StageRun:
    """Run one stage from rest at q0 to q1, planned (trapezoid segment) or unplanned (servo step)."""
    data = mujoco.MjData(model)
    c = LowerController(model, data)
    c.reset(q0)
    c.recording = True
    if planned:
        seg = c.command(q1)
        c.advance(seg.duration + PLANNED_SETTLE)
    else:
        c.step_to(q1)
        c.advance(STEP_RUN)
    r = c.record.arrays()
    ts = settle_time(r["t"], r["q"], q1)
    duration = seg.duration if planned else ts
    if not np.isfinite(duration):
        raise RuntimeError(
            f"{name} {'planned' if planned else 'unplanned'}: the arm did not settle within {STEP_RUN} s"
        )
    moving = r["t"] <= duration + 1e-9
    dt = model.opt.timestep
    ap = np.abs(r["power"][moving])
    if planned:
        r["q_ref"], r["qd_ref"], r["qdd_ref"] = seg.sample(r["t"])
    return StageRun(
        stage=name,
        mode="planned" if planned else "unplanned",
        duration=float(duration),
        settle_time=ts,
        j4_peak_torque=float(np.abs(r["tau"][:, 3]).max()),
        mean_power=ap.mean(axis=0),
        energy=ap.sum(axis=0) * dt,
        peak_torque=np.abs(r["tau"]).max(axis=0),
        trace=r,
    )


def id_check(run: StageRun) -> dict:
    """Inverse dynamics along the planned segment (the paper's 'MATLAB simulation') against the
    simulated servo torque (the paper's 'experimental platform'): signed error sim - model of J3..J6
    at its largest magnitude, and when."""
    r = run.trace
    moving = r["t"] <= run.duration + 1e-9
    tau_model = D.inverse_dynamics(r["q_ref"][moving], r["qd_ref"][moving], r["qdd_ref"][moving], limits=False)
    err = r["tau"][moving] - tau_model
    k = np.argmax(np.abs(err), axis=0)
    j = np.arange(6)
    return {
        "t": r["t"][moving],
        "tau_model": tau_model,
        "tau_sim": r["tau"][moving],
        "max_abs_error": np.abs(err).max(axis=0),
        "signed_error_at_max": err[k, j],
        "time_of_max": r["t"][moving][k],
        "rms_error": np.sqrt((err**2).mean(axis=0)),
    }


@dataclass
class StageExperiment:
    """Both modes of the three stages and the p3 model check."""

    planned: list[StageRun]
    unplanned: list[StageRun]
    id_p3: dict

    def cycle_mean_power(self, mode: str) -> np.ndarray:
        """Mean |power| per joint over one pick (p1 + p2 + p3 motion times) [W], as in Sec. 6.2."""
        runs = self.planned if mode == "planned" else self.unplanned
        return sum(r.energy for r in runs) / sum(r.duration for r in runs)

    def to_json(self) -> dict:
        """Both modes' stage numbers, the cycle's mean power per mode and the p3 model check, for JSON."""
        idc = self.id_p3
        return {
            "stages": [{"stage": s[0], "move": s[1]} for s in STAGES],
            "planned": [r.to_json() for r in self.planned],
            "unplanned": [r.to_json() for r in self.unplanned],
            "cycle_mean_power_W": {m: self.cycle_mean_power(m).tolist() for m in ("planned", "unplanned")},
            "id_check_p3": {
                k: np.asarray(idc[k]).tolist()
                for k in ("max_abs_error", "signed_error_at_max", "time_of_max", "rms_error")
            },
            "paper": {
                "j4_peak_torque_planned_Nm": list(P.PAPER_J4_PEAK_TORQUE_PLANNED),
                "j4_peak_torque_unplanned_Nm": list(P.PAPER_J4_PEAK_TORQUE_UNPLANNED),
                "j4_p1_unplanned_sec6_3_Nm": P.PAPER_J4_P1_UNPLANNED_SEC63,
                "j3_mean_power_planned_unplanned_W": list(P.PAPER_J3_MEAN_POWER),
                "j4_j5_mean_power_unplanned_W": list(P.PAPER_J4_J5_MEAN_POWER_UNPLANNED),
                "j6_mean_power_W": P.PAPER_J6_MEAN_POWER,
                "stage_time_planned_s": list(P.PAPER_STAGE_TIME_PLANNED),
                "stage_time_unplanned_s": list(P.PAPER_STAGE_TIME_UNPLANNED),
                "id_error_j3_j6_Nm": list(P.PAPER_ID_ERROR),
                "id_error_time_s": list(P.PAPER_ID_ERROR_TIME),
            },
        }


def stage_experiment(model: mujoco.MjModel | None = None) -> StageExperiment:
    """Sec. 6.2-6.4 in simulation: p1, p2, p3 with and without trajectory planning."""
    model = M.load_model() if model is None else model
    planned = [run_stage(model, q0, q1, True, name) for name, _, q0, q1 in STAGES]
    unplanned = [run_stage(model, q0, q1, False, name) for name, _, q0, q1 in STAGES]
    return StageExperiment(planned, unplanned, id_check(planned[2]))


# --- figures -----------------------------------------------------------------------------------


def _figure(*args, **kw):
    from matplotlib.figure import Figure

    return Figure(*args, **kw)


def plot_fig8(exp: StageExperiment, path: Path) -> Path:
    """Figure 8: J4 speed (top) and torque (bottom) per stage, planned vs unplanned."""
    fig = _figure(figsize=(12, 6), dpi=100)
    axes = fig.subplots(2, 3, sharex="col")
    for s, (name, move, _, _) in enumerate(STAGES):
        for run, style in ((exp.planned[s], "-"), (exp.unplanned[s], "--")):
            r = run.trace
            axes[0, s].plot(r["t"], r["qd"][:, 3] / DEG, style, lw=1.2, label=run.mode)
            axes[1, s].plot(r["t"], r["tau"][:, 3], style, lw=1.2, label=f"{run.mode} (peak {run.j4_peak_torque:.1f})")
        axes[0, s].set_title(f"({'abc'[s]}) {name} J4 speed: {move}", fontsize=9)
        axes[1, s].set_title(f"({'def'[s]}) {name} J4 torque", fontsize=9)
        axes[0, s].set_ylabel("deg/s")
        axes[1, s].set_ylabel("N m")
        axes[1, s].set_xlabel("t / s")
        for ax in axes[:, s]:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.suptitle("J4 in simulation (cf. paper Figure 8); torque = servo + gravity feed-forward", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_fig9(exp: StageExperiment, path: Path) -> Path:
    """Figure 9: J3-J6 torques in p3, simulated servo vs inverse dynamics, and their difference."""
    idc = exp.id_p3
    fig = _figure(figsize=(13, 4), dpi=100)
    axes = fig.subplots(1, 3, sharex=True)
    for j in range(2, 6):
        lab = P.JOINT_NAMES[j].upper()
        axes[0].plot(idc["t"], idc["tau_sim"][:, j], lw=1.2, label=lab)
        axes[1].plot(idc["t"], idc["tau_model"][:, j], lw=1.2, label=lab)
        axes[2].plot(idc["t"], idc["tau_sim"][:, j] - idc["tau_model"][:, j], lw=1.0, label=lab)
    titles = ("(a) simulated servo torque", "(b) inverse dynamics along the planned segment", "(c) error (a) - (b)")
    for ax, title in zip(axes, titles):
        ax.set_title(title, fontsize=9)
        ax.set_xlabel("t / s")
        ax.set_ylabel("N m")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("p3 (placement -> pre-picking), J3-J6 (cf. paper Figure 9)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    return path


def plot_cut_frame(
    path: Path, position_tol: float = 0.015, axis_tol: float = 15 * DEG, roll_tol: float = 20 * DEG
) -> Path:
    """The cut frame: fruit axis, cut point, tool approach axis, the roll reference and the tolerances
    (defaults as envs.config.PickConfig), in a side view and a view along the approach axis."""
    from matplotlib.patches import Circle, Ellipse, FancyArrowPatch, Wedge

    fig = _figure(figsize=(10, 4.6), dpi=100)
    ax1, ax2 = fig.subplots(1, 2)

    def arrow(ax, p, q, color, text, off=(0.0, 0.0)):
        ax.add_patch(FancyArrowPatch(p, q, arrowstyle="-|>", mutation_scale=14, color=color, lw=1.8))
        ax.text(q[0] + off[0], q[1] + off[1], text, color=color, fontsize=8)

    # side view (lengths in mm): branch along x, fruit hanging out of it with its base at the origin
    ax1.add_patch(Ellipse((0, 0), 300, 36, color="#5c8a3a", alpha=0.55))
    ax1.text(-150, -40, "parent branch (cladode)", fontsize=8, color="#3d6125")
    tilt = 60 * DEG  # fruit axis in the drawing, from base to tip
    a = np.array([np.cos(tilt), np.sin(tilt)])
    ax1.add_patch(Ellipse(tuple(a * 60), 110, 90, angle=np.degrees(tilt), color="#d6336c", alpha=0.55))
    ax1.plot(*(np.array([[0, 0], a * 12]).T), color="#3d6125", lw=6)  # short thick stem
    arrow(ax1, (0, 0), tuple(a * 150), "#a61e4d", "fruit axis\n(base -> tip)", (8, -25))
    arrow(ax1, tuple(a * 270), tuple(a * 175), "tab:blue", "tool approach\n= -fruit axis", (-105, 25))
    for sgn in (-1, 1):  # the cone of accepted tool axes, apex at the cut point
        b = np.array([np.cos(tilt + sgn * axis_tol), np.sin(tilt + sgn * axis_tol)])
        ax1.plot(*(np.array([b * 20, b * 270]).T), ":", color="tab:blue", lw=1)
    ax1.text(*(a * 270 + np.array([10, -10])), f"axis tolerance {axis_tol / DEG:.0f} deg", fontsize=8, color="tab:blue")
    ax1.add_patch(Circle((0, 0), position_tol / MM, fill=False, ls="--", color="k"))
    ax1.plot(0, 0, "o", color="gold", mec="k", ms=6)
    ax1.text(18, -18, f"cut point (TCP target)\nat the fruit base, +-{position_tol / MM:.0f} mm", fontsize=8)
    ax1.set_xlim(-170, 230)
    ax1.set_ylim(-80, 300)
    ax1.set_aspect("equal")
    ax1.set_title("(a) side view [mm]", fontsize=9)
    ax1.set_xticks([])
    ax1.set_yticks([])

    # view along the approach axis (tool z into the page): tool x/y, the four claws, the roll reference
    ax2.add_patch(Circle((0, 0), 1.0, fill=False, color="0.6"))
    for k in range(4):  # claws at 45 + k 90 deg from tool x (model.py)
        ang = np.pi / 4 + k * np.pi / 2
        ax2.plot(
            [0.35 * np.cos(ang), np.cos(ang)],
            [0.35 * np.sin(ang), np.sin(ang)],
            color="0.35",
            lw=5,
            solid_capstyle="round",
        )
    ax2.text(0.72, 0.9, "claws", fontsize=8, color="0.35")
    for k in range(4):  # roll tolerance around each of the four equivalent directions
        c = np.degrees(k * np.pi / 2)
        ax2.add_patch(Wedge((0, 0), 1.25, c - roll_tol / DEG, c + roll_tol / DEG, color="tab:orange", alpha=0.15))
    arrow(ax2, (0, 0), (1.35, 0), "tab:red", "tool x", (-0.3, 0.07))
    arrow(ax2, (0, 0), (0, 1.35), "tab:green", "tool y", (0.05, 0.0))
    ax2.plot(0, 0, "x", color="tab:blue", ms=9, mew=2)
    ax2.text(0.06, -0.18, "tool z (approach) into the page", fontsize=8, color="tab:blue")
    ax2.plot([-1.45, 1.45], [0.0, 0.0], color="#5c8a3a", lw=7, alpha=0.45)
    ax2.text(-1.45, -0.22, "parent branch direction\n(roll reference, mod 90 deg)", fontsize=8, color="#3d6125")
    ax2.text(
        -1.45,
        1.25,
        f"roll tolerance +-{roll_tol / DEG:.0f} deg\n(orange), about any of the\nfour claw gaps",
        fontsize=8,
        color="tab:orange",
    )
    ax2.set_xlim(-1.6, 1.6)
    ax2.set_ylim(-1.5, 1.6)
    ax2.set_aspect("equal")
    ax2.set_xticks([])
    ax2.set_yticks([])
    ax2.set_title("(b) along the approach axis: the blades straddle the stem", fontsize=9)
    fig.suptitle("V-cut pose: TCP at the cut point, tool z = -fruit axis, a claw gap along the branch", fontsize=10)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def shrink_png(path: Path, colors: int = 128) -> Path:
    """Re-save a PNG with a 128-colour palette: a third of the size, no visible change for plots."""
    from PIL import Image

    with Image.open(path) as im:
        q = im.convert("RGB").quantize(colors=colors, method=Image.Quantize.MEDIANCUT)
    q.save(path, optimize=True)
    return Path(path)


# --- report ------------------------------------------------------------------------------------


def _f(x: float, nd: int = 1) -> str:
    return f"{x:.{nd}f}"


def _row(cells) -> str:
    return "| " + " | ".join(str(c) for c in cells) + " |"


def _table(header, rows) -> list[str]:
    return [_row(header), _row(["---"] * len(header)), *(_row(r) for r in rows)]


def render_markdown(res: dict, exp: StageExperiment, ws: list[WorkspaceReport]) -> str:
    """paper.md from the computed results."""
    L: list[str] = ["# Paper reproductions (Lou et al., Agriculture 2024, 14, 2095)", ""]
    L += [
        "Generated by `python -m eval.paper`; the derivations are in `docs/model.md`. Base frame, "
        "z = 0 at the base (0.58 m above ground, Sec. 6.1).",
        "",
    ]

    # Table 3
    L += ["## Table 3: forward kinematics of the key poses", ""]
    rows = []
    for r in res["table3"]:
        q = r["q"]
        rows.append(
            [
                r["pose"],
                f"[{q[0]:.0f}, {q[1]:.0f} mm, {q[2]:.0f}, {q[3]:.0f}, {q[4]:.0f}, {q[5]:.0f}]",
                ", ".join(_f(v) for v in r["paper_mm"]),
                ", ".join(_f(v) for v in r["model_mm"]),
                ", ".join(_f(v) for v in r["residual_mm"]),
                _f(r["error_mm"], 2),
            ]
        )
    L += _table(
        ["pose", "joints [deg]", "paper x, y, z [mm]", "model x, y, z [mm]", "model - paper [mm]", "|error| [mm]"], rows
    )
    fit = res["picking_fit"]
    L += [
        "",
        "- Pre-picking and placement fix l1 = 272 mm, l3 = 500 mm and d1 = 0 (docs/model.md). The placement z "
        f"comes out {res['table3'][2]['model_mm'][2]:.1f} mm where Table 3 prints +13.7 mm: same magnitude, opposite "
        "sign, a sign typo (`P_PLACE` keeps the print, `P_PLACE_SIGN_FIXED` the correction).",
        f"- The picking row misses by {res['table3'][1]['error_mm']:.1f} mm. Its x is met (the arm's reach along x "
        f"is right), but its point lies {fit['plane_height_needed_mm']:.1f} mm from the J3 axis line in the arm plane "
        f"(rolled {fit['plane_roll_needed_deg']:.1f} deg, matching J3 = 35 deg) where l2 sin(J4) gives "
        f"{fit['plane_height_model_mm']:.1f} mm; l2 = {fit['l2_needed_mm']:.0f} mm would be needed, which breaks the "
        f"pre-picking row (z = dd + l2). With J5 = {fit['best_j5_deg']:.2f} deg instead of the printed "
        f"{fit['printed_j5_deg']:.0f} deg (the others as printed) the model meets the picking row to "
        f"{fit['best_error_mm']:.1f} mm: the printed J5 is most likely off by 5 deg.",
        "",
    ]

    # workspace
    L += ["## Workspace (Eq. 20 Monte Carlo, Sec. 6.1)", ""]
    rows = []
    for w in ws:
        b = w.bounds
        rows.append([f"Monte Carlo N = {w.n:,}", *(f"{b[a][0] / MM:.0f} .. {b[a][1] / MM:.0f}" for a in "xyz")])
    a = ws[0].analytic
    rows.append(["analytic reach", *(f"{a[k][0] / MM:.0f} .. {a[k][1] / MM:.0f}" for k in "xyz")])
    rows.append(["paper (Sec. 6.1)", *(f"{v[0]:.0f} .. {v[1]:.0f}" for v in P.PAPER_WORKSPACE_MM.values())])
    L += _table(["", "x [mm]", "y [mm]", "z [mm]"], rows)
    zg = ws[-1].to_json()["z_above_ground_mm"]
    reach, arm = P.L1 + P.L2 + P.L3, P.L2 + P.L3
    reach_244 = P.L11 + P.L12 + P.L2 + P.L3
    tall = P.JOINT_UPPER[1] - P.JOINT_LOWER[1] + 2 * arm
    pz = P.PAPER_WORKSPACE_MM["z"]
    ptall = pz[1] - pz[0]
    L += [
        "",
        f"z = 0 is the base frame, {P.BASE_HEIGHT / MM:.0f} mm above the ground (Sec. 6.1): the model's tool reaches "
        f"{zg[0]:.0f} .. {zg[1]:.0f} mm above ground (the paper: 0 .. 2180 mm; points below the ground are kinematic "
        f"only). The analytic reach is l1 + l2 + l3 = {reach / MM:.0f} mm from the J1 axis and the lift range "
        f"{P.JOINT_LOWER[1] / MM:.0f} .. {P.JOINT_UPPER[1] / MM:.0f} mm plus or minus l2 + l3 = {arm / MM:.0f} mm. "
        f"The paper's x/y extent of +-1100 mm is {reach / MM - 1100:.0f} mm short of the model's (and "
        f"{reach_244 / MM - 1100:.0f} mm short even with l1 = 244 mm), and its z range ({ptall:.0f} mm tall) is "
        f"{tall / MM - ptall:.0f} mm shorter than the lift stroke plus twice l2 + l3 ({tall / MM:.0f} mm) yet "
        f"reaches {pz[1] - a['z'][1] / MM:.0f} mm higher than the model's {a['z'][1] / MM:.0f} mm: no single d1 "
        "makes both of its z ends follow from Table 1.",
        "",
        "![workspace](workspace.png)",
        "",
    ]

    # statics
    L += ["## Static gravity torques at the Table 3 poses", ""]
    rows = [[g["pose"], *(_f(v, 2) for v in g["tau"])] for g in res["gravity"]]
    L += _table(["pose", "J1 [N m]", "J2 [N]", "J3 [N m]", "J4 [N m]", "J5 [N m]", "J6 [N m]"], rows)
    L += [
        "",
        "J2 carries links 2-6 (8.5 kg, 83.4 N) in every pose. J4 holds the most in the placement pose "
        "(upper arm nearly horizontal), J3 only where the arm plane is rolled (picking).",
        "",
    ]

    # stages
    L += ["## Trajectory planning vs none (Sec. 6.2-6.4), simulated", ""]
    L += [
        "Planned: `LowerController.command` (synchronized trapezoid, v = 30 deg/s, a = 16 deg/s^2, fitted), "
        f"run for the segment plus {PLANNED_SETTLE} s. Unplanned: `LowerController.step_to` (the servo target "
        "runs to the goal at the motors' own speed limit, 40 deg/s assumed, with no acceleration limit), "
        f"run {STEP_RUN} s; "
        "its stage time is when every joint stays within 1 deg of the target. "
        "Mean |power| = mean |tau qd| over the stage time; peak |torque| over the whole run. Torque is what "
        "the motor gives: position servo plus gravity feed-forward.",
        "",
    ]
    rows = []
    for s, (name, move, _, _) in enumerate(STAGES):
        p, u = exp.planned[s], exp.unplanned[s]
        pu = P.PAPER_J4_PEAK_TORQUE_UNPLANNED[s]
        pu_txt = f"{pu:.2f}" + (f" ({P.PAPER_J4_P1_UNPLANNED_SEC63:.2f} in Sec. 6.3)" if s == 0 else "")
        rows.append(
            [
                f"{name}: {move}",
                _f(p.duration, 2),
                _f(P.PAPER_STAGE_TIME_PLANNED[s], 1),
                _f(u.duration, 2),
                _f(P.PAPER_STAGE_TIME_UNPLANNED[s], 1),
                _f(p.j4_peak_torque, 2),
                _f(P.PAPER_J4_PEAK_TORQUE_PLANNED[s], 2),
                _f(u.j4_peak_torque, 2),
                pu_txt,
            ]
        )
    L += _table(
        [
            "stage",
            "T planned [s]",
            "paper",
            "T unplanned [s]",
            "paper",
            "J4 peak planned [N m]",
            "paper",
            "J4 peak unplanned [N m]",
            "paper",
        ],
        rows,
    )
    L += ["", "Mean |power| of J3-J6 per stage [W] (energy [J] in brackets):", ""]
    rows = []
    for s, (name, _, _, _) in enumerate(STAGES):
        for run in (exp.planned[s], exp.unplanned[s]):
            rows.append([name, run.mode, *(f"{run.mean_power[j]:.2f} ({run.energy[j]:.2f})" for j in range(2, 6))])
    cp, cu = exp.cycle_mean_power("planned"), exp.cycle_mean_power("unplanned")
    rows.append(["one pick (p1+p2+p3)", "planned", *(_f(cp[j], 2) for j in range(2, 6))])
    rows.append(["one pick (p1+p2+p3)", "unplanned", *(_f(cu[j], 2) for j in range(2, 6))])
    rows.append(["paper, one pick", "planned", _f(P.PAPER_J3_MEAN_POWER[0], 1), "-", "-", _f(P.PAPER_J6_MEAN_POWER, 1)])
    rows.append(
        [
            "paper, one pick",
            "unplanned",
            _f(P.PAPER_J3_MEAN_POWER[1], 1),
            _f(P.PAPER_J4_J5_MEAN_POWER_UNPLANNED[0], 1),
            _f(P.PAPER_J4_J5_MEAN_POWER_UNPLANNED[1], 1),
            _f(P.PAPER_J6_MEAN_POWER, 1),
        ]
    )
    L += _table(["stage", "mode", "J3", "J4", "J5", "J6"], rows)
    red = 1 - cp[2] / cu[2]
    paper_sum = P.PAPER_J3_MEAN_POWER[1] + sum(P.PAPER_J4_J5_MEAN_POWER_UNPLANNED) + P.PAPER_J6_MEAN_POWER
    share_u = cu[3] / cu[ARM].sum()
    ep, eu = (sum(r.energy for r in runs) for runs in (exp.planned, exp.unplanned))
    dt_max = max(abs(r.duration - t) for r, t in zip(exp.planned, P.PAPER_STAGE_TIME_PLANNED))
    L += [
        "",
        f"What agrees: in every stage the planned J4 peak torque is below the unplanned one, and over one "
        f"pick the planned J3 mean power is below the unplanned ({cp[2]:.2f} W vs {cu[2]:.2f} W, "
        f"{100 * red:.0f} % less; the paper: 4.3 vs 11.4 W, 62.28 %). The planned stage times follow from the "
        f"fitted limits (within {dt_max:.2f} s of 3.3 / 4.0 / 4.3 s) and the planned J4 peaks are of the paper's size, "
        "because in both they are mostly the gravity load of the arm.",
        "",
        "What does not, and why:",
        "",
        "- The unplanned runs. The paper's unplanned moves took 2.0 / 1.6 / 3.0 s, 25-40 deg/s on average: "
        "the HCA motors' own position mode limits speed. Our step mode does the same (target rate-limited at "
        f"an assumed {np.degrees(P.MOTOR_SPEED[3]):.0f} deg/s, no acceleration limit), so the arm starts with a "
        f"velocity jump; it settles in {min(u.duration for u in exp.unplanned):.2f}-"
        f"{max(u.duration for u in exp.unplanned):.2f} s "
        f"with J4 peaks of {min(u.j4_peak_torque for u in exp.unplanned):.1f}-"
        f"{max(u.j4_peak_torque for u in exp.unplanned):.1f} N m. "
        "Servo gains, torque limits and armature are assumed too (the paper gives none), so the peaks agree "
        "in size and ordering (planned below unplanned in every stage) rather than digit for digit.",
        "- Mean powers. We integrate mechanical |tau qd|, which vanishes when a joint holds still; the HCA "
        "feedback is most likely electrical input power, which pays copper losses for every holding torque "
        "(J4 and J5 against gravity the whole time) and friction. Hence the paper's J4 41.4 W and J6 2.5 W "
        "'in both modes' where our mechanical J6 power is near zero. Our unplanned means are higher mostly "
        "because about the same work is done in less time "
        f"(J4 over one pick: {eu[3]:.1f} J unplanned vs {ep[3]:.1f} J planned).",
        "- The real arm has friction, backlash and structural resonance (Sec. 6.3 blames resonance for the "
        "unplanned torque spikes); the model is rigid and frictionless.",
        f"- The paper's own sums: 4.3 -> 11.4 W is indeed 62.28 %, but with the unplanned means of Sec. 6.2 J4 "
        f"is 41.4 / {paper_sum:.1f} W = {100 * 41.4 / paper_sum:.0f} % of J3-J6, not 'more than 65 %' (our "
        f"unplanned share: {100 * share_u:.0f} %). The p1 unplanned J4 peak is printed as 12.51 N m in Sec. 6.3 and "
        "12.31 N m in Sec. 7 and the abstract.",
        "",
        "![Figure 8](fig8_j4.png)",
        "",
    ]

    # ID check
    idc = exp.id_p3
    L += ["## Dynamics model vs simulated servo torque along the planned p3 (Sec. 6.4)", ""]
    rows = []
    for k, j in enumerate(range(2, 6)):
        rows.append(
            [
                P.JOINT_NAMES[j].upper(),
                f"{idc['signed_error_at_max'][j]:+.3f} at {idc['time_of_max'][j]:.2f} s",
                _f(idc["rms_error"][j], 3),
                f"{P.PAPER_ID_ERROR[k]:+.2f} at {P.PAPER_ID_ERROR_TIME[k]:.2f} s",
            ]
        )
    L += _table(["joint", "ours: max error sim - model [N m]", "ours: rms [N m]", "paper: max error"], rows)
    L += [
        "",
        "The model is `dynamics.inverse_dynamics` along the planned segment (q, qd, qdd of the trapezoid): "
        "the paper's MATLAB simulation. The simulated torque is the servo's (MuJoCo, same inertias): the paper's "
        "platform. Our errors are the servo's tracking transients at the trapezoid's acceleration steps; the "
        "paper's -2.76 N m (J4 at 0.36 s) also contains friction and vibration, which the simulation lacks.",
        "",
        "![Figure 9](fig9_p3.png)",
        "",
    ]

    # Table 2
    L += ["## Table 2 read as point masses about the CAD origin", ""]
    rows = []
    for r in res["inertia"]:
        rows.append(
            [
                r["link"],
                _f(r["mass"], 1),
                _f(r["Ixx"], 3),
                _f(r["Iyy"], 3),
                _f(r["Izz"], 3),
                _f(r["Ixz"], 3),
                _f(r["Iyy_minus_Ixx_plus_Izz"], 3),
                _f(r["x_along_arm"], 3),
                _f(r["z_height"], 3),
                _f(r["Ixz_point_mass"], 3),
                "-" if r["mid_l1_244"] is None else _f(r["mid_l1_244"], 3),
                f"{r['eigenvalues'][0]:.4f}",
                f"{r['triangle_margin']:+.4f}",
            ]
        )
    L += _table(
        [
            "link",
            "m [kg]",
            "Ixx",
            "Iyy",
            "Izz",
            "Ixz",
            "Iyy - (Ixx + Izz)",
            "sqrt(Izz/m) [m]",
            "sqrt(Ixx/m) [m]",
            "m x z",
            "mid-length, l1 = 244 mm [m]",
            "least eigenvalue",
            "triangle margin",
        ],
        rows,
    )
    bad = [str(r["link"]) for r in res["inertia"] if r["triangle_margin"] < 0]
    L += [
        "",
        "Inertias in kg m^2; triangle margin = l1 + l2 - l3 of the sorted principal moments (>= 0 for a "
        f"rigid body). As printed, the tensors of links {', '.join(bad)} break the triangle inequality: "
        "a point mass sits exactly on it and rounding pushes it over. See docs/model.md for the reading.",
        "",
    ]
    return "\n".join(L)


def run(out: Path, samples: int = 1_000_000, seed: int = 0, cut_frame: Path | None = None) -> dict:
    """Compute everything, write paper.md, paper.json and the PNGs into `out`; return the JSON dict."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    sizes = sorted({P.PAPER_WORKSPACE_SAMPLES, int(samples)})
    steps = ["table 3", *(f"workspace N={n:,}" for n in sizes), "gravity", "stages", "figures"]
    res: dict = {}
    ws: list[WorkspaceReport] = []
    with tqdm(steps, desc="paper", unit="step") as bar:
        for step in bar:
            bar.set_postfix_str(step)
            if step == "table 3":
                res["table3"] = table3_rows()
                res["picking_fit"] = picking_fit()
            elif step.startswith("workspace"):
                ws.append(workspace_report(sizes[len(ws)], seed))
            elif step == "gravity":
                res["gravity"] = gravity_table()
                res["inertia"] = inertia_reading()
            elif step == "stages":
                exp = stage_experiment()
            else:
                pngs = [
                    W.plot_workspace(ws[-1].points, out / "workspace.png", max_3d=10_000, max_2d=60_000),
                    plot_fig8(exp, out / "fig8_j4.png"),
                    plot_fig9(exp, out / "fig9_p3.png"),
                ]
                if cut_frame is not None:
                    pngs.append(plot_cut_frame(Path(cut_frame)))
                for path in pngs:
                    shrink_png(path)
    res["workspace"] = [w.to_json() for w in ws]
    res["workspace_z_convention"] = f"z = 0 at the base frame, {P.BASE_HEIGHT} m above the ground (Sec. 6.1)"
    res["experiment"] = exp.to_json()
    (out / "paper.md").write_text(render_markdown(res, exp, ws) + "\n")
    (out / "paper.json").write_text(json.dumps(res, indent=1, default=float, allow_nan=False) + "\n")
    print(summary(res, exp, ws))
    return res


def summary(res: dict, exp: StageExperiment, ws: list[WorkspaceReport]) -> str:
    """Short plain-text summary for the terminal."""
    L = ["Table 3 (model - paper, mm):"]
    for r in res["table3"]:
        L.append(
            f"  {r['pose']:<26} " + " ".join(f"{v:+8.1f}" for v in r["residual_mm"]) + f"   |e| = {r['error_mm']:.2f}"
        )
    fit = res["picking_fit"]
    L.append(f"  picking with J5 = {fit['best_j5_deg']:.2f} deg: |e| = {fit['best_error_mm']:.2f} mm")
    L.append("Workspace [mm] (paper x +-1100, y +-1100, z -700..1600):")
    for w in ws:
        L.append(
            f"  N = {w.n:>9,}: "
            + "  ".join(f"{a} {w.bounds[a][0] / MM:6.0f}..{w.bounds[a][1] / MM:5.0f}" for a in "xyz")
        )
    a = ws[0].analytic
    L.append("  analytic:     " + "  ".join(f"{k} {a[k][0] / MM:6.0f}..{a[k][1] / MM:5.0f}" for k in "xyz"))
    L.append("Gravity torque [N m; J2 N]:")
    for g in res["gravity"]:
        L.append(f"  {g['pose']:<12} " + " ".join(f"{v:7.2f}" for v in g["tau"]))
    L.append("Stages: T planned / unplanned [s], J4 peak planned / unplanned [N m] (paper in brackets)")
    for s, (name, _, _, _) in enumerate(STAGES):
        p, u = exp.planned[s], exp.unplanned[s]
        L.append(
            f"  {name}: T {p.duration:.2f} ({P.PAPER_STAGE_TIME_PLANNED[s]}) / {u.duration:.2f}"
            f" ({P.PAPER_STAGE_TIME_UNPLANNED[s]})"
            f"   J4 {p.j4_peak_torque:.2f} ({P.PAPER_J4_PEAK_TORQUE_PLANNED[s]}) / {u.j4_peak_torque:.2f}"
            f" ({P.PAPER_J4_PEAK_TORQUE_UNPLANNED[s]})"
        )
    cp, cu = exp.cycle_mean_power("planned"), exp.cycle_mean_power("unplanned")
    L.append(
        "  one pick, mean |power| J3..J6 [W]: planned "
        + " ".join(f"{v:.2f}" for v in cp[ARM])
        + " | unplanned "
        + " ".join(f"{v:.2f}" for v in cu[ARM])
        + "  (paper J3: 4.3 / 11.4)"
    )
    e = exp.id_p3
    L.append(
        "  p3 model vs sim, max |error| J3..J6 [N m]: "
        + " ".join(f"{v:.3f}" for v in e["max_abs_error"][ARM])
        + "  (paper up to 2.76)"
    )
    return "\n".join(L)


def main(argv: list[str] | None = None) -> int:
    """`make paper`: the reproductions of the paper's tables and figures as JSON, Markdown and plots in --out."""
    ap = argparse.ArgumentParser(prog="python -m eval.paper", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("docs/reports"), help="output folder (default docs/reports)")
    ap.add_argument(
        "--samples", type=int, default=1_000_000, help="workspace samples besides the paper's 10^4 (default 10^6)"
    )
    ap.add_argument("--seed", type=int, default=0, help="workspace random seed")
    ap.add_argument(
        "--cut-frame", type=Path, default=None, help="also draw the cut-frame figure here (docs/cut_frame.png)"
    )
    args = ap.parse_args(argv)
    if args.samples < 1:
        ap.error(f"--samples must be >= 1, got {args.samples}")
    run(args.out, args.samples, args.seed, args.cut_frame)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
