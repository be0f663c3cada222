"""python -m eval --world (issue 16, the living orchard): the baselines on DragonFruitPick-v1's living
preset and a YAML world, the records' living fields, the enclosed bucket's row, the gentle rule's
failure reason and summary, the batched path equal to the one-by-one one, and the errors."""

import dataclasses
import json

import pytest

from eval import runner
from eval.__main__ import main
from eval.aggregate import summarize
from eval.batch import BatchRunner
from eval.episodes import EpisodeRunner, env_config, episode_seed, resolve_world
from eval.pool import run_episodes
from eval.records import LIVING_KEYS, EpisodeRecord
from eval.report import summary_markdown


def _plain(rec) -> dict:
    d = dataclasses.asdict(rec)
    d.pop("wall_s")  # wall-clock times differ run to run
    d["policy_stats"].pop("planning_time", None)
    return d


@pytest.fixture(scope="module")
def living(tmp_path_factory):
    """scripted and rrt_connect side by side on the living world, 4 episodes each, batched."""
    out = tmp_path_factory.mktemp("living")
    cmp = runner.compare(["scripted", "rrt_connect"], 4, 7, out, world="living", workers=1, progress=False)
    return out, cmp


def test_baselines_run_on_the_living_world(living):
    out, cmp = living
    fields = {"mix": "living", "branches": "compliant", "wind": "windy", "detection": "live", "contact": "gentle"}
    assert cmp["mix"] == "living" and cmp["world"] == {"name": "living", "fields": fields} and cmp["same_scenes"]
    assert json.loads((out / "compare.json").read_text())["world"] == cmp["world"]
    assert "World `living`: `mix=living`, `branches=compliant`" in (out / "compare.md").read_text()
    assert "successes below bruise_force (15 N)" in (out / "compare.md").read_text()
    for lab in ("scripted", "rrt_connect"):
        res = json.loads((out / lab / "results.json").read_text())
        assert res["world"] == cmp["world"] and list(res)[list(res).index("mix") + 1] == "world"
        assert res["successes"] >= 2, lab  # both reach the clear scenes of these seeds
        g = res["gentle"]
        assert g["successes"] == res["successes"] and g["share_below_bruise"] == 1.0  # harder pushes end it
        md = (out / lab / "summary.md").read_text()
        assert "World `living`" in md and "## Gentle contact" in md
        for d in res["episodes_detail"]:
            keys = list(d)
            assert keys[keys.index("contact_steps") + 1 : keys.index("contact_steps") + 3] == list(LIVING_KEYS)
            assert d["branch_force_peak"] >= 0 and isinstance(d["fruit_contact"], bool)
            assert EpisodeRecord.from_json(d).to_json() == d
            if d["success"]:
                assert d["branch_force_peak"] < 15.0


def test_baselines_get_the_v1_env_whose_obs_starts_with_v0s():
    from envs.observation import OBS_LAYOUT, OBS_LAYOUT_LIVE

    # v0's parts first, by name and size (v1's goal_error is the exact IK); the baselines read the env
    assert [p[:2] for p in OBS_LAYOUT_LIVE[: len(OBS_LAYOUT)]] == [p[:2] for p in OBS_LAYOUT]
    for spec in ("scripted", "rrt_connect"):
        env = EpisodeRunner(spec, None, world="living").env
        assert env.version == "v1" and env.config.living and env.config.mix == "living"
        assert env.observation_space.shape == (sum(size for _, size, *_ in OBS_LAYOUT_LIVE),)
    assert EpisodeRunner("scripted").env.version == "v0"  # no world: as before


def test_gentle_pushes_are_not_collision_failures(living):
    """Seed 7, episode 2 (heavy): scripted pushes a cladode gently for most of the episode and times
    out; under the strict rule that contact would have made it a collision failure."""
    out, _ = living
    res = json.loads((out / "scripted" / "results.json").read_text())
    for d in res["episodes_detail"]:
        if d["failure"] == "collision":
            assert d["hard_collision"] or d["contact_steps"] > 0
    pushed = [d for d in res["episodes_detail"] if not d["success"] and d["collision"] and not d["hard_collision"]]
    assert pushed and all(d["failure"] != "collision" for d in pushed)


def test_failure_replay_uses_the_recorded_world(living):
    from eval.failures import analyze

    out, _ = living
    res = json.loads((out / "scripted" / "results.json").read_text())
    a = analyze(res, draws=0, workers=1, progress=False)
    assert a["world"] == res["world"] and a["failures"] == res["episodes"] - res["successes"]
    assert "not reproduced" not in a["verdicts"]


def test_enclosed_row_only_where_records_have_it(tmp_path):
    res = runner.evaluate("scripted", 2, 7, tmp_path, "enclosed", workers=1, progress=False, world="living")
    assert list(res["by_bucket"]) == ["enclosed"] and res["mix"] == "enclosed"
    assert "| enclosed | 2 |" in (tmp_path / "summary.md").read_text()
    assert res["world"]["fields"]["mix"] == "enclosed"  # --mix on top of the preset's
    recs = [EpisodeRecord.from_json(d) for d in res["episodes_detail"]]
    other = dataclasses.replace(recs[0], bucket="heavy")
    kw = dict(policy="p", spec="p", seed=0, mix="m", workers=1, wall_s=1.0, cycle=False)
    assert "enclosed" not in summarize([other], **kw)["by_bucket"]
    assert "enclosed" not in summary_markdown(summarize([other], **kw))


def test_a_yaml_world_with_breeze_runs(tmp_path):
    world = tmp_path / "breeze.yaml"
    world.write_text("branches: compliant\nwind: breeze\n")
    out = tmp_path / "run"
    assert main(["--policy", "scripted", "--world", str(world), "--episodes", "2", "--seed", "3", "--workers", "1",
                 "--out", str(out), "--no-progress"]) == 0  # fmt: skip
    res = json.loads((out / "results.json").read_text())
    assert res["mix"] == "default"  # the YAML has no mix: the default one
    assert res["world"] == {"name": str(world), "fields": {"branches": "compliant", "wind": "breeze"}}
    assert "gentle" not in res  # the strict rule
    assert all(set(LIVING_KEYS) <= set(d) for d in res["episodes_detail"])
    assert f"World `{world}`: `branches=compliant`, `wind=breeze`." in (out / "summary.md").read_text()


def test_no_world_writes_what_it_wrote(tmp_path):
    res = runner.evaluate("scripted", 1, 0, tmp_path, workers=1, progress=False)
    assert res["mix"] == "default" and "world" not in res and "gentle" not in res
    assert not set(LIVING_KEYS) & set(res["episodes_detail"][0])
    assert "World" not in (tmp_path / "summary.md").read_text()
    assert env_config(None).mix == "default" and env_config("heavy") == env_config("heavy", None)


def test_batch_records_equal_one_by_one_on_the_living_world():
    tasks = [(i, episode_seed(7, i)) for i in range(5)]
    for spec in ("scripted", "rrt_connect"):
        one = EpisodeRunner(spec, None, world="living")
        want = [_plain(one.run(*t)) for t in tasks]
        batch = BatchRunner(spec, None, num_envs=3, num_threads=2, world=resolve_world("living"))
        got = [_plain(r) for _, r in sorted(batch.run(tasks), key=lambda pr: pr[0])]
        batch.close()
        assert got == want, spec
    a = run_episodes("scripted", 4, seed=7, workers=1, progress=False, batch=1, world="living")
    b = run_episodes("scripted", 4, seed=7, workers=1, progress=False, batch=4, world="living")
    assert [_plain(r) for r in a] == [_plain(r) for r in b]


@pytest.mark.parametrize(
    "world, text, needle",
    [
        ("nosuch", None, "unknown world 'nosuch': expected a preset (living) or a YAML file"),
        ("bad.yaml", "wind: [\n", "not valid YAML"),
        ("field.yaml", "branches: compliant\nwindd: breeze\n", "unknown config field 'windd'"),
        ("rigid.yaml", "wind: breeze\n", "'wind' = 'breeze' needs branches='compliant'"),
        ("list.yaml", "- 1\n", "expected a mapping of PickConfig fields, got list"),
        ("dir", "", "cannot read it"),
    ],
)
def test_bad_worlds_exit_2_in_one_line(world, text, needle, tmp_path, capsys):
    path = tmp_path / world
    if world == "dir":
        path.mkdir()
    elif text is not None:
        path.write_text(text)
    arg = str(path) if text is not None else world
    with pytest.raises(SystemExit) as done:
        main(["--policy", "scripted", "--world", arg, "--episodes", "1", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert done.value.code == 2 and needle in err and err.count("\n") == 1, err


@pytest.mark.parametrize(
    "policy, needle",
    [
        ("ppo_best4", "policy 'ppo_best4' was trained on DragonFruitPick-v0, but world 'living' has living-orchard"),
        ("proposal_ppo8", "policy 'proposal_ppo8' reads observations of 171 elements, but world 'living' gives 177"),
    ],
)
def test_a_learned_policy_of_another_observation_is_refused(policy, needle, tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        main(["--compare", f"scripted,{policy}", "--world", "living", "--episodes", "1", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert done.value.code == 2 and needle in err and err.count("\n") == 1, err
    with pytest.raises(ValueError, match="its observation layout would not match"):
        runner.evaluate(policy, 1, 0, tmp_path / "x", workers=1, progress=False, world="living")


def test_a_living_mix_without_a_world_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as done:
        main(["--policy", "scripted", "--mix", "living", "--episodes", "1", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert done.value.code == 2 and "--mix living: config field 'mix' = 'living' has enclosed scenes" in err


def test_a_bruise_is_a_collision_failure_without_the_collision_reward_term():
    """The failure reason reads the env's contact_blocks, not the reward: with reward.collision = 0 a
    straight push that bruises a cladode and does not succeed still fails as a collision."""
    from eval.episodes import EpisodeRunner, World

    world = World("living, no collision term", {"preset": "living", "reward": {"collision": 0.0}})
    runner = EpisodeRunner("scripted", mix=None, world=world)
    rec = runner.run(91, 100094)  # living_windy's scripted episode 91: a heavy scene it bruises, no hard contact
    assert rec.branch_force_peak > runner.env.config.bruise_force and not rec.success and not rec.hard_collision
    assert rec.steps == 150 and rec.failure == "collision"  # not "timeout": the bruise blocked it


def test_a_policy_trained_in_a_world_is_told_to_run_there():
    """proposal_living8 reads the live camera's 177 elements: without a world (171) the runner refuses
    it at once, naming the world it was trained in, instead of failing at the first act."""
    from eval.episodes import EpisodeRunner

    with pytest.raises(ValueError, match=r"gives 171 \(detection='reset'\).*evaluate it with --world living"):
        EpisodeRunner("proposal_living8")
    assert EpisodeRunner("proposal_living8", mix=None, world="living").env.config.detection == "live"
