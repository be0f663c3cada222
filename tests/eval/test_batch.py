"""The evaluation's batch (several episodes at a time on the batched env) gives the records of the
episodes run one by one."""

import dataclasses

import numpy as np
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


def test_a_v1_policy_is_evaluated_in_v1(tmp_path):
    from envs.observation import OBS_DIM_V1
    from policies.learned import layout_meta, save_policy

    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(8, OBS_DIM_V1)) * 0.01, np.zeros(8)), (rng.normal(size=(6, 8)) * 0.01, np.zeros(6))]
    meta = {"n_layers": 2, "obs_dim": OBS_DIM_V1, "activation": "tanh", "env_id": "DragonFruitPick-v1"}
    save_policy(
        tmp_path / "v1.npz",
        layers,
        np.zeros(OBS_DIM_V1),
        np.ones(OBS_DIM_V1),
        {**meta, "obs_layout": layout_meta("v1")},
    )
    one = run_episodes(str(tmp_path / "v1.npz"), 2, seed=4, workers=1, progress=False, batch=1)
    two = run_episodes(str(tmp_path / "v1.npz"), 2, seed=4, workers=1, progress=False, batch=2)
    assert [_plain(r) for r in one] == [_plain(r) for r in two] and all(r.steps > 0 for r in one)
