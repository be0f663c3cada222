"""Paper reproductions (eval.paper): Table 3 residuals, workspace bounds, the planning experiment's
qualitative result and stage times, and the CLI's files."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs.robot import params as P
from eval import paper

ROOT = Path(__file__).resolve().parents[2]


def test_table3_rows_fixed_rows_match_and_the_two_paper_errors_show():
    rows = {r["pose"]: r for r in paper.table3_rows()}
    assert rows["pre-picking"]["error_mm"] < 5
    assert rows["placement (z sign fixed)"]["error_mm"] < 5
    # as printed, the placement z is off by twice 13.7 mm; the picking row by about 44 mm
    assert rows["placement (as printed)"]["residual_mm"][2] == pytest.approx(-27.1, abs=1.0)
    assert 35 < rows["picking"]["error_mm"] < 55
    fit = paper.picking_fit()
    assert fit["best_j5_deg"] == pytest.approx(-40.0, abs=0.5) and fit["best_error_mm"] < 2


def test_workspace_report_small_n_within_analytic_bounds():
    w = paper.workspace_report(5000, seed=3)
    assert w.points.shape == (5000, 3)
    for ax in "xyz":
        lo, hi = w.bounds[ax]
        alo, ahi = w.analytic[ax]
        assert alo - 1e-9 <= lo < hi <= ahi + 1e-9
    j = w.to_json()
    assert j["bounds_mm"]["x"][1] == pytest.approx(w.bounds["x"][1] / P.MM)
    assert j["z_above_ground_mm"][0] == pytest.approx((w.bounds["z"][0] + P.BASE_HEIGHT) / P.MM)


def test_gravity_table_holds_the_lift_load():
    g = paper.gravity_table()
    assert [r["pose"] for r in g] == ["pre-picking", "picking", "placement"]
    for r in g:  # J2 carries links 2-6
        assert r["tau"][1] == pytest.approx(P.LINK_MASS[1:].sum() * P.GRAVITY, rel=1e-9)


def test_settle_time_is_the_last_entry_into_the_band():
    t = np.arange(1, 6) * 0.1
    q = np.zeros((5, 6))
    q[:, 3] = [0.5, 0.0, 0.5, 0.0, 0.0]
    assert paper.settle_time(t, q, np.zeros(6)) == pytest.approx(0.4)
    q[-1, 3] = 0.5
    assert paper.settle_time(t, q, np.zeros(6)) == np.inf


@pytest.fixture(scope="module")
def exp():
    return paper.stage_experiment()


def test_planning_lowers_j4_peak_torque_in_every_stage(exp):
    for p, u in zip(exp.planned, exp.unplanned):
        assert p.j4_peak_torque < u.j4_peak_torque, p.stage


def test_planning_lowers_j3_mean_power_over_one_pick(exp):
    assert exp.cycle_mean_power("planned")[2] < exp.cycle_mean_power("unplanned")[2]
    # and the J3 energy of the stages where J3 moves (p1, p2)
    for s in (0, 1):
        assert exp.planned[s].energy[2] < exp.unplanned[s].energy[2]


def test_planned_stage_times_match_the_paper(exp):
    for run, t_paper in zip(exp.planned, P.PAPER_STAGE_TIME_PLANNED):
        assert run.duration == pytest.approx(t_paper, abs=0.2), run.stage
        assert run.settle_time <= run.duration + paper.PLANNED_SETTLE


def test_model_torque_follows_the_simulated_servo_along_p3(exp):
    e = exp.id_p3["max_abs_error"]
    assert e.shape == (6,) and np.all(np.isfinite(e))
    assert np.all(e[2:] < 2.76)  # the paper's largest model error


def test_cli_writes_report_files(tmp_path):
    out = tmp_path / "rep"
    cut = tmp_path / "cut_frame.png"
    r = subprocess.run(
        [sys.executable, "-m", "eval.paper", "--samples", "20000", "--out", str(out), "--cut-frame", str(cut)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 0, r.stderr
    assert "Table 3" in r.stdout
    for name in ("paper.md", "paper.json", "workspace.png", "fig8_j4.png", "fig9_p3.png"):
        assert (out / name).stat().st_size > 0, name
    assert cut.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    data = json.loads((out / "paper.json").read_text())
    assert [w["n"] for w in data["workspace"]] == [10_000, 20_000]
    assert len(data["experiment"]["planned"]) == 3
    md = (out / "paper.md").read_text()
    assert "## Table 3" in md and "fig8_j4.png" in md
