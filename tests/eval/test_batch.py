"""The evaluation's batch (several episodes at a time on the batched env) gives the records of the
episodes run one by one."""

import dataclasses

import pytest

from eval.batch import BatchRunner
from eval.episodes import EpisodeRunner, episode_seed
from eval.pool import run_episodes


def _plain(rec) -> dict:
    d = dataclasses.asdict(rec)
    d.pop("wall_s")  # wall-clock times differ run to run
    d["policy_stats"].pop("planning_time", None)
    return d


@pytest.mark.parametrize("spec, cycle", [("scripted", False), ("rrt_connect", False), ("scripted", True)])
def test_batch_records_equal_one_by_one(spec, cycle):
    tasks = [(i, episode_seed(7, i)) for i in range(7)]
    tasks.append((7, episode_seed(7, 7), {"bucket": "heavy"}, 123))  # reset options and a policy seed
    one = EpisodeRunner(spec, "heavy", cycle)
    want = [_plain(one.run(*t)) for t in tasks]
    batch = BatchRunner(spec, "heavy", cycle, num_envs=3, num_threads=2)
    got = [_plain(r) for _, r in sorted(batch.run(tasks), key=lambda pr: pr[0])]
    batch.close()
    assert got == want
    assert any(not d["success"] for d in want) or spec == "rrt_connect"


def test_run_episodes_batch_sizes_agree():
    a = run_episodes("scripted", 5, seed=3, workers=1, progress=False, batch=1)
    b = run_episodes("scripted", 5, seed=3, workers=1, progress=False, batch=4)
    assert [_plain(r) for r in a] == [_plain(r) for r in b]
    with pytest.raises(ValueError, match="batch must be >= 1, got 0"):
        run_episodes("scripted", 2, workers=1, progress=False, batch=0)
