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
