"""The typed episode record: every committed results.json's episodes read back and write out unchanged."""

import json
from pathlib import Path

import pytest

from eval.records import CycleRecord, EpisodeRecord

ROOT = Path(__file__).resolve().parents[2]
COMMITTED = sorted((ROOT / "docs" / "reports").rglob("results.json"))


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: str(p.relative_to(ROOT / "docs" / "reports").parent))
def test_committed_episodes_round_trip(path):
    for d in json.loads(path.read_text())["episodes_detail"]:
        rec = EpisodeRecord.from_json(d)
        assert json.dumps(rec.to_json()) == json.dumps(d)  # same keys, order and values
        assert isinstance(rec.peak_torque, tuple) and (rec.cycle is None or isinstance(rec.cycle, CycleRecord))

