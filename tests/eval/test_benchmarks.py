"""The benchmarks on real heavy scenes. Planner attempts: more attempts never give a slower path (the
first attempt is the one-attempt plan, and the fastest is kept). Timings are printed, not asserted."""

import numpy as np

from eval.benchmarks import planner


def test_more_attempts_never_plan_a_slower_path(capsys):
    res = planner.main(["--scenes", "3"])
    assert res["path_s_4"] <= res["path_s_2"] <= res["path_s_1"]
    assert all(res[f"plan_s_{k}"] > 0 for k in planner.ATTEMPTS)
    assert "4 attempt(s)" in capsys.readouterr().out


def test_decision_benchmark_measures_every_part(capsys):
    from eval.benchmarks import decision

    res = decision.main(["--scenes", "2"])
    for part in ("ik", "network", "decision_network", "decision_uniform", "refine_round_network"):
        assert np.isfinite(res[f"{part}_mean_s"]) and res[f"{part}_mean_s"] > 0 and res[f"{part}_p95_s"] > 0
    assert "K = 8" in capsys.readouterr().out
