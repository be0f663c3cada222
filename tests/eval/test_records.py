"""The typed episode record: every committed results.json's episodes read back and write out unchanged,
and a fresh episode writes the committed keys in their order."""

import json
from pathlib import Path

import pytest

from eval.episodes import EpisodeRunner, episode_seed
from eval.records import CycleRecord, EpisodeRecord, strip_timing

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = sorted((ROOT / "docs" / "reports").rglob("results.json"))


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: str(p.relative_to(ROOT / "docs" / "reports").parent))
def test_committed_episodes_round_trip(path):
    for d in json.loads(path.read_text())["episodes_detail"]:
        rec = EpisodeRecord.from_json(d)
        assert json.dumps(rec.to_json()) == json.dumps(d)  # same keys, order and values
        assert isinstance(rec.peak_torque, tuple) and (rec.cycle is None or isinstance(rec.cycle, CycleRecord))


def test_a_fresh_episode_writes_the_committed_keys():
    keys = {"cycle" in p.parts: list(json.loads(p.read_text())["episodes_detail"][0]) for p in COMMITTED}
    for cycle in (False, True):
        rec = EpisodeRunner("scripted", mix="clear", cycle=cycle).run(0, episode_seed(1, 0))
        assert rec.success and list(rec.to_json()) == keys[cycle]
        assert strip_timing(EpisodeRecord.from_json(rec.to_json()).to_json()) == strip_timing(rec.to_json())
    failed = EpisodeRecord.from_json({**rec.to_json(), "success": False, "cycle": None})
    assert failed.cycle_run and failed.to_json()["cycle"] is None


def test_report_diff_finds_a_changed_outcome_and_passes_the_committed_reports(capsys) -> None:
    from eval.report_diff import main, outcome_mismatches

    old = {"episodes_detail": [{"seed": 1, "success": True, "wall_s": 0.1}, {"seed": 2, "success": False}]}
    slower = {"episodes_detail": [{"seed": 1, "success": True, "wall_s": 9.0}, {"seed": 2, "success": False}]}
    assert outcome_mismatches(old, slower) == []  # timing is not an outcome
    flipped = {"episodes_detail": [{"seed": 1, "success": True}, {"seed": 2, "success": True}]}
    assert outcome_mismatches(old, flipped) == [1]
    assert outcome_mismatches(old, {"episodes_detail": old["episodes_detail"][:1]}) == [1]
    assert main(["--rev", "HEAD"]) == 0  # the committed reports against themselves
    assert "0 differing" in capsys.readouterr().out
    assert main(["--reports", "no/such/folder"]) == 2
