"""The evaluation runner and its CLI: Wilson intervals, seeding and reproducibility across worker
counts, failure reasons, the picking cycle, side-by-side runs and the exit status on bad input."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from eval import episodes, pool
from eval.records import strip_timing
from eval.stats import describe, wilson
from policies.registry import PolicyFileNotFoundError, known_policies, make_policy, policy_label

ROOT = Path(__file__).resolve().parents[2]


def cli(*args, cwd=ROOT):
    return subprocess.run([sys.executable, "-m", "eval", *args], capture_output=True, text=True, cwd=cwd, timeout=120)


# -- Wilson score intervals ---------------------------------------------------------------------
@pytest.mark.parametrize(
    "k, n, lo, hi",
    [
        (0, 10, 0.0, 0.2775),
        (5, 10, 0.2366, 0.7634),
        (10, 10, 0.7225, 1.0),
        # the paper's field result, 53/80, by hand: centre (p + z^2/2n)/(1 + z^2/n) = 0.68651/1.04802
        # = 0.65505, half z sqrt(p(1-p)/n + z^2/4n^2)/(1 + z^2/n) = 1.96 * 0.054268/1.04802 = 0.10149
        (53, 80, 0.5536, 0.7565),
    ],
)
def test_wilson_known_values(k, n, lo, hi):
    got = wilson(k, n)
    assert got[0] == pytest.approx(lo, abs=1e-4) and got[1] == pytest.approx(hi, abs=1e-4)


def test_wilson_is_the_score_test_inversion():
    """Independently: the bounds are the roots p of (phat - p)^2 = z^2 p (1 - p) / n."""
    z = 1.96
    for k, n in [(1, 7), (53, 80), (199, 200), (3, 1000)]:
        ph = k / n
        a = 1 + z * z / n
        roots = np.sort(np.roots([a, -(2 * ph + z * z / n), ph * ph]).real)
        assert wilson(k, n) == pytest.approx(tuple(roots), abs=1e-12)
    assert wilson(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson(3, 2)
    assert describe([3.0, 1.0, 2.0])["median"] == 2.0 and describe([]) is None


# -- pieces ---------------------------------------------------------------------------------------
def test_seed_rule_and_failure_precedence():
    assert episodes.episode_seed(0, 5) == 5 and episodes.episode_seed(2, 3) == 2 * 100003 + 3
    fr = episodes.failure_reason
    assert fr(True, False, True, True, True, True) is None
    assert fr(False, True, False, True, True, False) == "collision"
    assert fr(False, False, True, True, True, True) == "collision"  # any contact
    assert fr(False, False, False, True, True, True) == "unreachable"
    assert fr(False, False, False, False, True, True) == "target_lost"
    assert fr(False, False, False, False, False, True) == "timeout"
    assert fr(False, False, False, False, False, False) == "other"


def test_registry_names_and_errors(tmp_path):
    names = known_policies()
    assert names[:2] == ["scripted", "rrt_connect"]
    assert make_policy("scripted").name == "scripted"
    with pytest.raises(ValueError, match="known policies: scripted, rrt_connect"):
        make_policy("no_such_policy")
    missing = tmp_path / "nope.npz"
    with pytest.raises(FileNotFoundError, match="nope.npz") as e:
        make_policy(str(missing))
    assert isinstance(e.value, PolicyFileNotFoundError) and str(missing) in str(e.value)
    assert policy_label("scripted") == "scripted" and policy_label("runs/x/ppo_a/policy.npz") == "ppo_a"


def test_scripted_on_clear_scenes_mostly_succeeds():
    recs = pool.run_episodes("scripted", 8, seed=3, mix="clear", workers=1, progress=False)
    assert [r.seed for r in recs] == [3 * 100003 + i for i in range(8)]
    assert all(r.bucket == "none" for r in recs)
    assert sum(r.success for r in recs) >= 6
    for r in recs:
        assert (r.failure is None) == r.success
        assert r.time_s == pytest.approx(r.steps * 0.1)
        assert len(r.peak_torque) == 6 and r.energy > 0


# -- the CLI: reproducibility ------------------------------------------------------------------
@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("eval")
    out = {}
    for name, workers in (("a", "1"), ("b", "1"), ("w2", "2")):
        p = cli(
            "--policy",
            "scripted",
            "--episodes",
            "6",
            "--seed",
            "7",
            "--workers",
            workers,
            "--no-progress",
            "--out",
            str(base / name),
        )
        assert p.returncode == 0, p.stderr
        out[name] = json.loads((base / name / "results.json").read_text())
    out["dir"] = base
    return out


def test_results_files_and_keys(runs):
    res = runs["a"]
    for key in (
        "policy",
        "episodes",
        "seed",
        "mix",
        "success_rate",
        "success_ci95",
        "by_bucket",
        "collision_rate",
        "mean_time_s",
        "failures",
        "episodes_detail",
    ):
        assert key in res
    assert res["episodes"] == len(res["episodes_detail"]) == 6
    k = sum(r["success"] for r in res["episodes_detail"])
    assert res["success_rate"] == k / 6 and res["success_ci95"] == pytest.approx(list(wilson(k, 6)))
    assert sum(res["failures"].values()) == 6 - k
    assert sum(v["episodes"] for v in res["by_bucket"].values()) == 6
    for f in ("summary.md", "success_vs_occlusion.png"):
        assert (runs["dir"] / "a" / f).stat().st_size > 0
    assert "| success rate |" in (runs["dir"] / "a" / "summary.md").read_text()


def test_summary_line_says_contact_rate_apart_from_collision_failures(runs):
    """The line python -m eval prints said "collision 16.7 %" (any contact, successes included)
    beside "failures collision 2", as the comparison table did."""
    import io

    from eval.report import print_summary

    buf = io.StringIO()
    print_summary(runs["a"], file=buf)
    line = buf.getvalue()
    assert f"contact rate {100 * runs['a']['collision_rate']:.1f} %" in line, line
    assert "; collision " not in line, line


def test_same_seed_same_results(runs):
    assert strip_timing(runs["a"]) == strip_timing(runs["b"])


def test_two_workers_match_one(runs):
    one = strip_timing(runs["a"]["episodes_detail"])
    two = strip_timing(runs["w2"]["episodes_detail"])
    assert one == two


# -- the CLI: bad input ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "args, needle",
    [
        (["--policy", "no_such_policy"], "unknown policy 'no_such_policy'"),
        (["--policy", "missing/policy_file.npz"], "not found: missing/policy_file.npz"),
        (["--policy", "scripted", "--episodes", "0"], "episodes must be >= 1"),
        (["--policy", "scripted", "--episodes", "-4"], "episodes must be >= 1"),
        (["--policy", "scripted", "--mix", "foggy"], "unknown mix 'foggy'"),
        ([], "--policy or --compare"),
        (["--policy", "scripted", "--out", "/proc/forbidden"], "--out /proc/forbidden: cannot write there"),
    ],
)
def test_bad_input_exits_2(args, needle, tmp_path):
    p = cli(*args, *([] if "--out" in args else ["--out", str(tmp_path / "o")]))
    assert p.returncode == 2, (p.stdout, p.stderr)
    err = p.stderr.strip()
    assert needle in err and "Traceback" not in err and len(err.splitlines()) == 1, err
    assert err.count("no_such_policy") <= 1  # the name once, not "policy 'x': unknown policy 'x'"


def test_corrupt_policy_file_exits_2(tmp_path):
    bad = tmp_path / "broken.npz"
    bad.write_bytes(b"this is not a zip archive at all\x00\x01")
    p = cli("--policy", str(bad), "--episodes", "2", "--out", str(tmp_path / "o"))
    assert p.returncode == 2, (p.stdout, p.stderr)
    err = p.stderr.strip()
    assert "broken.npz" in err and "Traceback" not in err and len(err.splitlines()) == 1, err


# -- the picking cycle and side by side ---------------------------------------------------------
def test_cycle_reports_stages(tmp_path):
    p = cli(
        "--policy",
        "scripted",
        "--episodes",
        "3",
        "--seed",
        "1",
        "--mix",
        "clear",
        "--workers",
        "1",
        "--cycle",
        "--no-progress",
        "--out",
        str(tmp_path),
    )
    assert p.returncode == 0, p.stderr
    res = json.loads((tmp_path / "results.json").read_text())
    cyc = res["cycle"]
    assert cyc["episodes"] == sum(r["success"] for r in res["episodes_detail"]) >= 1
    assert cyc["paper"]["time_per_fruit_s"] == 42.4 and cyc["paper"]["field_success"] == pytest.approx(0.6625)
    for s in ("p1", "cut", "p2", "p3"):
        st = cyc["stages"][s]
        assert st["mean_time_s"] > 0 and len(st["peak_torque_j3_j6_mean"]) == 4 and len(st["energy_j3_j6_mean"]) == 4
    # the cut turns J6 by 90 deg and back at 30 deg/s, 16 deg/s^2: two moves of 3 + 1.875 s
    assert cyc["stages"]["cut"]["mean_motion_s"] == pytest.approx(2 * (90 / 30 + 30 / 16), abs=0.01)
    one = next(r["cycle"] for r in res["episodes_detail"] if r["success"])
    assert one["cycle_time_s"] == pytest.approx(sum(v["time_s"] for v in one["stages"].values()))
    assert one["stages"]["cut"]["peak_torque_j3_j6"][3] > 0  # J6 worked
    md = (tmp_path / "summary.md").read_text()
    assert "Picking cycle" in md and "42.4 s per fruit" in md


def test_compare_same_seeds(tmp_path):
    p = cli(
        "--compare",
        "scripted,scripted",
        "--episodes",
        "3",
        "--seed",
        "2",
        "--workers",
        "1",
        "--no-progress",
        "--out",
        str(tmp_path),
    )
    assert p.returncode == 0, p.stderr
    cmp = json.loads((tmp_path / "compare.json").read_text())
    assert cmp["policies"] == ["scripted", "scripted-2"] and cmp["same_scenes"]
    a, b = (cmp["overall"][k] for k in cmp["policies"])
    assert a["success_rate"] == b["success_rate"] and math.isclose(a["mean_time_s"], b["mean_time_s"])
    for f in ("compare.md", "success_vs_occlusion.png", "scripted/results.json", "scripted-2/summary.md"):
        assert (tmp_path / f).is_file()
    md = (tmp_path / "compare.md").read_text()
    assert "| success [95 % CI] |" in md and "Contact rate: episodes in which the arm touched" in md
    assert "] %" not in md  # the unit once per cell: "84.0 % [79.4, 87.7]"
