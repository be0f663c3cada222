"""Every shipped policy loads from the zoo with its model card and replays the first episodes of its
committed evaluation exactly (the same seeds, steps and outcomes), clear and heavy scenes: the default
mix, or for a policy trained in the living orchard its living-mix report, in that report's world."""

import json
from pathlib import Path

import pytest

from eval.episodes import EpisodeRunner, results_world
from policies.learned import load_policy
from policies.registry import ZOO_DIR, zoo_entries

ROOT = Path(__file__).resolve().parents[2]
#: Where each kind of shipped policy's committed default-mix evaluation lives.
REPORTS = {"via": ROOT / "docs" / "reports" / "proposal_default"}
#: The policies trained in another world than v1's defaults, and their committed evaluation there.
WORLD_REPORTS = {
    n: ROOT / "docs" / "reports" / "living_trained" for n in ("proposal_living8", "proposal_living8_pretrain")
}
REPORT = ROOT / "docs" / "reports" / "eval_default"


def test_the_zoo_ships_a_policy():
    assert zoo_entries(), f"no policy in {ZOO_DIR}"


@pytest.mark.parametrize("name", zoo_entries())
def test_shipped_policy_replays_its_committed_evaluation(name):
    policy = load_policy(ZOO_DIR / name / "policy.npz")
    card = (ZOO_DIR / name / "MODEL_CARD.md").read_text()
    if policy.kind == "via":
        assert name.endswith("_pretrain") or f"| candidates K | {policy.via.k} |" in card
    else:
        assert f"| steps | {policy.meta['steps']:,} |" in card
    report = WORLD_REPORTS.get(name) or REPORTS.get(policy.kind, REPORT)
    results = json.loads((report / name / "results.json").read_text())
    detail = results["episodes_detail"]
    recorded = detail[:2] + [r for r in detail if r["bucket"] == "heavy"][:2]
    world = results_world(results)
    runner = EpisodeRunner(name, mix=results["mix"], world=world) if world else EpisodeRunner(name)
    for rec in recorded:
        got = runner.run(rec["index"], rec["seed"])
        assert (got.success, got.failure, got.steps) == (rec["success"], rec["failure"], rec["steps"]), rec["index"]


def test_the_planner_free_policy_runs_without_ompl():
    """The shipped planner-free policy evaluates with OMPL made unimportable, and no planner is built."""
    import subprocess
    import sys

    code = (
        "import sys; sys.modules['ompl'] = None\n"
        "from eval.episodes import EpisodeRunner\n"
        "for spec in ('proposal_ppo8', 'proposal_ppo8+refine'):\n"
        "    rec = EpisodeRunner(spec, mix='heavy').run(0, 7)\n"
        "    print(rec.success, rec.policy_stats['via'])\n"
        "loaded = [m for m in sys.modules if sys.modules[m] is not None]\n"
        "assert not any(m.startswith(('ompl', 'policies.planner')) for m in loaded)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "True"] * 2, out.stdout  # a heavy scene, solved through a via-point
