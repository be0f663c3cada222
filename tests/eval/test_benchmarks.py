"""The planner-attempts benchmark on real heavy scenes: more attempts never give a slower path (the
first attempt is the one-attempt plan, and the fastest is kept). Timings are printed, not asserted."""

from eval.benchmarks import planner


def test_more_attempts_never_plan_a_slower_path(capsys):
    res = planner.main(["--scenes", "3"])
    assert res["path_s_4"] <= res["path_s_2"] <= res["path_s_1"]
    assert all(res[f"plan_s_{k}"] > 0 for k in planner.ATTEMPTS)
    assert "4 attempt(s)" in capsys.readouterr().out
