"""The proposal network's recipe: demonstrations that the decision's own check accepts, the one-step
PPO env, a config that names its bad fields, and a smoke run whose regression learns and whose file
runs as a planner-free policy."""

import hashlib
import json

import numpy as np
import pytest

from policies.registry import make_policy
from policies.via_decision import decode
from training.proposal_env import T_REF, ProposalEnv, SceneSource
from training.proposal_labels import LabelSettings, collect, label_scene
from training.proposal_train import ProposalConfig, kept_epoch, train


def test_labels_are_clear_decisions_fastest_first():
    src, s = SceneSource(), LabelSettings(uniform=64, refine=16, labels=4, pool=12)
    found = 0
    for seed in range(10_000_000, 10_000_012):
        scene = src.blocked(seed)
        if scene is None:
            continue
        labels, steps = label_scene(src, scene, s, np.random.default_rng(seed))
        assert list(steps) == sorted(steps) and len(labels) <= s.labels
        for row, n in zip(labels, steps):
            reward, clear, t = src.score(scene, row, time_weight=1.0)  # the label as the only candidate
            assert clear and t == pytest.approx(n * src.dt) and reward == pytest.approx(1 + (T_REF - t) / T_REF)
        codes = labels[:, :6]
        assert all(np.abs(codes[i] - codes[j]).max() >= s.spread for i in range(len(codes)) for j in range(i))
        found += len(labels) > 0
    assert found >= 3
    d = collect(list(range(10_000_000, 10_000_012)), s, workers=1, progress=False)
    assert d["obs"].shape[0] == d["labels"].shape[0] == found and d["obs"].shape[1] == 171
    assert int(d["tried"]) == 12 and d["mask"][:, 0].all()


def test_labels_keep_their_wider_margin_where_one_does():
    """labels.margin: each label keeps it and the decision's own zones (a label the decision would
    refuse is no label); where no candidate does, the labels are the decision's; the default draws
    exactly the labels it drew before the setting (their digest at commit 68fefb2)."""
    src = SceneSource()
    base = LabelSettings(uniform=64, refine=16, labels=4, pool=12)
    wide = LabelSettings(uniform=64, refine=16, labels=4, pool=12, margin=0.03)
    kept = fell_back = 0
    digest = hashlib.sha256()
    for seed in range(10_000_000, 10_000_016):
        scene = src.blocked(seed)
        if scene is None:
            continue
        plain, steps = label_scene(src, scene, base, np.random.default_rng(seed))
        if seed < 10_000_012:
            digest.update(np.ascontiguousarray(plain, np.float64).tobytes() + np.asarray(steps, np.int64).tobytes())
        labels, _ = label_scene(src, scene, wide, np.random.default_rng(seed))
        c = src.checker
        paths = (
            [
                c.motion.predict(scene.start, v, scene.goal, int(k))[0]
                for v, k in zip(*decode(labels, scene.start, scene.goal))
            ]
            if len(labels)
            else []
        )
        assert all(c.clear(p, scene.zones) for p in paths)  # the decision accepts every label
        if paths and all(c.clear(p, c.zones(scene.start, scene.goal, 0.03)) for p in paths):
            kept += 1
        elif len(labels):  # none kept 30 mm: the decision's labels, the same as without the setting
            assert np.array_equal(labels, plain)
            fell_back += 1
    assert kept >= 2 and fell_back >= 1
    assert digest.hexdigest()[:16] == "f92d0764b1974395"


def test_kept_epoch_is_the_least_held_out_loss(tmp_path):
    log = [{"epoch": 1, "val_loss": 0.5}, {"epoch": 2, "val_loss": 0.3}, {"epoch": 3, "val_loss": 0.4}]
    assert kept_epoch(log, True)["epoch"] == 2 and kept_epoch(log, False)["epoch"] == 3 and kept_epoch([], True) is None
    s = _train(
        tmp_path,
        "name: smoke_best\nk: 4\nworkers: 1\nlabel_seeds: 40\npretrain_epochs: 12\npretrain_best: true\n"
        "pretrain_lr: 0.01\nppo_steps: 0\ncurve_episodes: 1\nlabels: {uniform: 48, refine: 8}\n",
    )
    best = kept_epoch(s["pretrain"], True)
    assert s["pretrain_kept"] == best  # recorded for the model card, which does not import the trainer
    assert best["epoch"] < 12 and best["val_loss"] < s["pretrain"][-1]["val_loss"]  # it overfits, and is kept early
    # the exported regression is the kept epoch's: its held-out loss, recomputed from the file's numpy
    # network on the same split (pretrain: torch.manual_seed(seed), then randperm), is the best one
    import torch

    from training.proposal_train import _set_loss

    pol = make_policy(str(tmp_path / "run" / "policy_pretrain.npz"))
    data = np.load(tmp_path / "run" / "labels.npz")
    n = len(data["obs"])
    torch.manual_seed(0)
    val = torch.randperm(n)[: max(1, n // 10)].numpy()
    pred = torch.as_tensor(np.array([pol.mlp(o) for o in data["obs"][val]]), dtype=torch.float32).view(-1, 4, 7)
    loss = float(_set_loss(pred, torch.as_tensor(data["labels"][val]), torch.as_tensor(data["mask"][val]), 0.1))
    assert loss == pytest.approx(best["val_loss"], rel=1e-4)


def test_proposal_env_rewards_and_bad_action():
    env = ProposalEnv(k=8)
    obs, info = env.reset(seed=3)
    assert obs.shape == (171,) and env.scene is not None
    c, sc = env.source.checker, env.scene
    assert not c.clear(c.motion.predict(sc.start, sc.goal, sc.goal, 0)[0], sc.zones)  # blocked
    with pytest.raises(ValueError, match="expected 56 finite values"):
        env.step(np.full(56, np.nan))
    _, r, term, trunc, info = env.step(np.zeros(56))
    assert term and not trunc and (r == 0.0) != info["clear"]
    if info["clear"]:  # the decision's reward: full or half, by the margin kept, for the path's time
        t = info["predicted_time"]
        assert r == pytest.approx(1 + (T_REF - t) / T_REF) or r == pytest.approx(0.5 * (1 + (T_REF - t) / T_REF))
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros(56))


@pytest.mark.parametrize(
    "text, needle",
    [
        ("k: 8\nlabl_seeds: 3\n", "labl_seeds"),
        ("k: 0\n", "'k' = 0"),
        ("world: nowhere\n", "'world' = 'nowhere': unknown world 'nowhere'"),
        ("push: 'yes'\n", "'push' = 'yes', expected true or false"),
        ("pretrain_best: 1\n", "'pretrain_best' = 1, expected true or false"),
        ("pretrain_weight_decay: -0.1\n", "'pretrain_weight_decay' = -0.1, expected a number >= 0"),
        ("labels: {margin: 0.005}\n", r"'labels.margin' = 0.005, expected null or a clearance in \[0.012, 0.1\]"),
    ],
)
def test_config_names_bad_fields(tmp_path, text, needle):
    p = tmp_path / "c.yaml"
    p.write_text(text)
    with pytest.raises(ValueError, match=needle):
        ProposalConfig.load(p)


def _train(tmp_path, config_text: str) -> dict:
    """A smoke run of the recipe from a YAML config's text, into tmp_path/run; its summary."""
    p = tmp_path / "c.yaml"
    p.write_text(config_text)
    return train(ProposalConfig.load(p), tmp_path / "run", progress=False)


def test_smoke_run_learns_and_ships_a_planner_free_policy(tmp_path):
    s = _train(
        tmp_path,
        "name: smoke\nk: 4\nworkers: 1\nlabel_seeds: 60\npretrain_epochs: 25\nppo_steps: 128\n"
        "curve_every: 128\ncurve_episodes: 1\nlabels: {uniform: 48, refine: 8}\n"
        "ppo: {n_steps: 64, batch_size: 32, n_epochs: 2}\n",
    )
    losses = [e["train_loss"] for e in s["pretrain"]]
    assert losses[-1] < 0.5 * losses[0]  # the regression learns the demonstrations
    assert s["ppo_decisions"] >= 128 and s["ppo"]
    # the regressed proposals already clear most blocked scenes in PPO's first rollout
    assert s["ppo"][0]["clear_rate"] > 0.3 and s["ppo"][0]["mean_predicted_time"] > 0
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["scenes_labelled"] == s["scenes_labelled"] > 10
    pol = make_policy(str(tmp_path / "run" / "policy.npz"))
    assert pol.kind == "via" and pol.env_version == "v1"
    from envs.picking import DragonFruitPickV1Env

    env = DragonFruitPickV1Env()
    obs, _ = env.reset(seed=4, options={"bucket": "heavy"})
    pol.reset(env)
    a = pol.act(obs)
    assert a.shape == (6,) and np.all(np.abs(a) <= 1) and "decision_time" in pol.stats()


def test_a_living_run_ships_a_live_camera_policy_with_the_push_fallback(tmp_path):
    """Trained in the living preset: the live camera's 177-element observation in the labels and the
    file's header, the push fallback on, the curve with the enclosed bucket; refused by the still camera."""
    from envs.picking import DragonFruitPickV1Env
    from eval.episodes import check_policy_world
    from policies.learned import PolicyFileError

    s = _train(
        tmp_path,
        "name: smoke_living\nk: 4\nworld: living\npush: true\nworkers: 1\nlabel_seeds: 30\npretrain_epochs: 2\n"
        "ppo_steps: 64\ncurve_every: 64\ncurve_episodes: 1\nlabels: {mix: {partial: 0.3, heavy: 0.7}, uniform: 24,"
        " refine: 4, pool: 6, labels: 2}\nppo: {n_steps: 64, batch_size: 32, n_epochs: 1}\n",
    )
    labels = np.load(tmp_path / "run" / "labels.npz")
    assert labels["obs"].shape == (s["scenes_labelled"], 177) and s["scenes_labelled"] > 5
    assert {"success_enclosed", "success_heavy"} <= set(s["curve"][0])
    pol = make_policy(str(tmp_path / "run" / "policy.npz"))
    assert (pol.obs_dim, pol.via.push, pol.meta["detection"], pol.meta["world"]) == (177, True, "live", "living")
    env = DragonFruitPickV1Env(preset="living")
    obs, _ = env.reset(seed=4, options={"bucket": "enclosed"})
    pol.reset(env)
    assert np.abs(pol.act(obs)).max() > 0 and pol.via.stats()["pushed"]  # nothing keeps clear: it pushes
    from envs.config import PickConfig

    world = "eval/worlds/living_reset_camera.yaml"
    still = PickConfig.with_fields({"preset": "living", "detection": "reset"}, {})
    with pytest.raises(ValueError, match=f"reads observations of 177 elements, but world '{world}' gives 171"):
        check_policy_world(pol, "smoke_living", still, world)
    obs, _ = DragonFruitPickV1Env().reset(seed=4)
    with pytest.raises(PolicyFileError, match=r"expected \(177,\)"):
        pol.act(obs)
    from training.proposal_report import main as ship

    assert ship(["--run", str(tmp_path / "run"), "--zoo", str(tmp_path / "zoo")]) == 0
    card = (tmp_path / "zoo" / "smoke_living" / "MODEL_CARD.md").read_text()
    assert "Trained in the world `living`" in card and "pushes the cladodes in the way aside" in card
    assert "| decisions | wall [min] | none | partial | heavy | enclosed | all |" in card
    assert "Reproduce: `python -m training.proposal_train --config training/configs/smoke_living.yaml" in card


def test_bad_label_settings_and_a_mix_without_blocked_scenes(tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("labels: {labels: 0}\n")
    with pytest.raises(ValueError, match="'labels.labels' = 0"):
        ProposalConfig.load(p)
    p.write_text("pretrain_batch: 0\n")
    with pytest.raises(ValueError, match="'pretrain_batch' = 0"):
        ProposalConfig.load(p)
    env = ProposalEnv(k=2, mix="clear")
    with pytest.raises(RuntimeError, match="no blocked scene in 200 draws of mix 'clear'"):
        env.reset(seed=0)


def test_cli_refuses_an_empty_config_and_a_used_run_directory(tmp_path, capsys):
    from training.proposal_train import main

    empty = tmp_path / "empty.yaml"
    for text in ("", "{}\n"):  # an empty mapping too: it started a full default run
        empty.write_text(text)
        assert main(["--config", str(empty), "--out", str(tmp_path / "r")]) == 2
        assert "is empty" in capsys.readouterr().err
    run = tmp_path / "run"
    run.mkdir()
    (run / "policy.npz").write_bytes(b"x")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("name: x\n")
    assert main(["--config", str(cfg), "--out", str(run)]) == 2
    assert "already holds a run (policy.npz): --force" in capsys.readouterr().err
    assert (run / "policy.npz").read_bytes() == b"x"  # nothing lost


def test_weight_decay_regresses_with_adamw(monkeypatch):
    """pretrain_weight_decay > 0: the regression's optimizer is AdamW with that decay (0: Adam)."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize

    from training.proposal_train import pretrain

    made = []
    for name in ("Adam", "AdamW"):
        real = getattr(torch.optim, name)
        monkeypatch.setattr(torch.optim, name, lambda *a, _r=real, _n=name, **kw: made.append((_n, kw)) or _r(*a, **kw))
    vec = VecNormalize(DummyVecEnv([lambda: ProposalEnv(k=4)]), norm_reward=False)
    model = PPO("MlpPolicy", vec, n_steps=64, batch_size=32, seed=0, device="cpu")
    rng = np.random.default_rng(0)
    data = {
        "obs": rng.normal(size=(20, 171)).astype(np.float32),
        "labels": rng.uniform(-1, 1, (20, 2, 7)).astype(np.float32),
        "mask": np.ones((20, 2), bool),
    }
    for decay in (0.0, 0.01):
        pretrain(model, vec, data, ProposalConfig(k=4, pretrain_epochs=1, pretrain_weight_decay=decay), [])
    assert [n for n, _ in made] == ["Adam", "AdamW"] and made[1][1]["weight_decay"] == 0.01
