"""Failure analysis on real episodes: an oracle camera, other planner draws, contact with branches the
camera missed, and the CLI's errors. Episode 397 of the committed default-mix report (seed 1) is an
RRT-Connect collision with a branch the camera did not detect."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from envs.config import PickConfig
from envs.jsonable import jsonable
from envs.picking import DragonFruitPickEnv
from eval import failures
from eval.aggregate import summarize
from eval.episodes import EpisodeRunner, episode_seed
from eval.records import EpisodeRecord
from eval.report import summary_markdown

ROOT = Path(__file__).resolve().parents[2]
UNSEEN_HIT = 397


@pytest.fixture(scope="module")
def unseen_hit() -> dict:
    """The runner's record of the evaluated episode and a results dict holding only it."""
    rec = EpisodeRunner("rrt_connect").run(UNSEEN_HIT, episode_seed(1, UNSEEN_HIT))
    return {"policy": "rrt_connect", "policy_spec": "rrt_connect", "mix": "default", "seed": 1, "episodes": 1,
            "episodes_detail": [rec.to_json()]}  # fmt: skip


def test_detect_all_sees_every_branch_and_is_validated():
    env = DragonFruitPickEnv(PickConfig())
    seed = episode_seed(1, UNSEEN_HIT)
    env.reset(seed=seed)
    n = len(env.scene.layout.branches)
    assert len(env.seen_layout().branches) < n  # the camera misses one here
    env.reset(seed=seed, options={"detect_all": True})
    assert env.seen_layout().branches == env.scene.layout.branches and n > 0
    with pytest.raises(ValueError, match="detect_all.*'yes'.*True or False"):
        env.reset(seed=seed, options={"detect_all": "yes"})


def test_collision_with_an_undetected_branch_is_flagged(unseen_hit):
    rec = unseen_hit["episodes_detail"][0]
    assert rec["failure"] == "collision" and rec["contact_unseen"]
    res = summarize([EpisodeRecord.from_json(rec)], policy="rrt_connect", spec="rrt_connect", seed=1, mix="default",
                    workers=1, wall_s=1.0, cycle=False)  # fmt: skip
    assert res["collision_failures_unseen"] == 1
    assert "1 touched a branch the camera did not detect" in summary_markdown(res)


def test_clear_episode_touches_nothing_unseen():
    rec = EpisodeRunner("rrt_connect").run(0, episode_seed(1, 0))
    assert rec.success and not rec.contact_unseen and rec.policy_stats["path_time"] > 0


def test_oracle_camera_saves_the_perception_failure(unseen_hit):
    a = failures.analyze(unseen_hit, draws=2, workers=1, progress=False)
    assert a["failures"] == 1 and a["draws"] == 2
    e = a["episodes_detail"][0]
    assert e["verdict"] == "perception" and e["oracle_camera"]["success"] and e["contact_unseen"]
    assert 0 <= e["draw_successes"] <= 2 and e["path_time"] > 0
    assert a["verdicts"] == {"perception": 1}
    md = failures.failures_markdown(a)
    assert f"| {UNSEEN_HIT} | heavy | collision | yes |" in md and "| perception | 1 |" in md


def test_other_planner_draws_change_the_path():
    r = EpisodeRunner("rrt_connect")
    seed = episode_seed(1, UNSEEN_HIT)
    paths = [r.run(0, seed, policy_seed=failures._draw_seed(seed, k)).policy_stats["path_time"] for k in (1, 2, 1)]
    assert paths[0] == paths[2] and paths[0] != paths[1]


def test_policy_without_draws_and_no_failures():
    rec = EpisodeRunner("scripted").run(0, episode_seed(1, 0))
    results = {"policy": "scripted", "policy_spec": "scripted", "mix": "default", "seed": 1, "episodes": 1,
               "episodes_detail": [rec.to_json()]}  # fmt: skip
    a = failures.analyze(results, draws=4, workers=1, progress=False)
    assert rec.success and a["failures"] == 0 and a["draws"] == 0 and a["verdicts"] == {}
    with pytest.raises(ValueError, match="draws must be >= 0, got -1"):
        failures.analyze({"policy_spec": "scripted", "mix": "default", "episodes_detail": []}, draws=-1)


def test_cli_writes_reports_and_rejects_bad_input(tmp_path, unseen_hit):
    def cli(*args):
        return subprocess.run(
            [sys.executable, "-m", "eval.failures", *args], capture_output=True, text=True, cwd=ROOT, timeout=300
        )

    r = cli(str(tmp_path / "missing"))
    assert r.returncode == 2 and "results.json" in r.stderr
    (tmp_path / "results.json").write_text(json.dumps({"policy": "x"}))
    r = cli(str(tmp_path))
    assert r.returncode == 2 and "has no 'policy_spec'" in r.stderr
    (tmp_path / "results.json").write_text(json.dumps(jsonable(unseen_hit)))
    r = cli(str(tmp_path), "--draws", "0", "--workers", "1", "--no-progress")
    assert r.returncode == 0 and "perception: 1" in r.stdout, r.stderr
    got = json.loads((tmp_path / "failures.json").read_text())
    assert got["episodes_detail"][0]["verdict"] == "perception"
    assert (tmp_path / "failures.md").read_text().startswith("# Why rrt_connect failed")
    assert np.isfinite(got["episodes_detail"][0]["path_time"])


def test_help_shows_every_verdict_and_the_eval_example_exists(capsys):
    """eval.failures --help stopped at "Each failure gets one verdict:"; eval's example named a policy
    file that does not exist."""
    import re

    from eval.__main__ import __doc__ as eval_doc
    from eval.failures import VERDICTS, main

    with pytest.raises(SystemExit):
        main(["--help"])
    shown = capsys.readouterr().out
    assert all(f'"{v}"' in shown for v in VERDICTS), shown
    root = Path(__file__).resolve().parents[2]
    for path in re.findall(r"policies/zoo/\S+\.npz", eval_doc):
        assert (root / path).exists(), path
