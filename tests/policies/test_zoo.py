"""Every shipped policy loads from the zoo with its model card and replays the first episodes of its
committed default-mix evaluation exactly (the same seeds, steps and outcomes), clear and heavy scenes."""

import json
from pathlib import Path

import pytest

from eval.episodes import EpisodeRunner
from policies.learned import load_policy
from policies.registry import ZOO_DIR, zoo_entries

ROOT = Path(__file__).resolve().parents[2]
REPORT = ROOT / "docs" / "reports" / "eval_default"


def test_the_zoo_ships_a_policy():
    assert zoo_entries(), f"no policy in {ZOO_DIR}"


@pytest.mark.parametrize("name", zoo_entries())
def test_shipped_policy_replays_its_committed_evaluation(name):
    policy = load_policy(ZOO_DIR / name / "policy.npz")
    card = (ZOO_DIR / name / "MODEL_CARD.md").read_text()
    assert f"| steps | {policy.meta['steps']:,} |" in card
    detail = json.loads((REPORT / name / "results.json").read_text())["episodes_detail"]
    recorded = detail[:2] + [r for r in detail if r["bucket"] == "heavy"][:2]
    runner = EpisodeRunner(name)
    for rec in recorded:
        got = runner.run(rec["index"], rec["seed"])
        assert (got.success, got.failure, got.steps) == (rec["success"], rec["failure"], rec["steps"]), rec["index"]
