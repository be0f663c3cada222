"""Pickle-free policy files: round trip, and clear errors for missing or corrupt files."""

import numpy as np
import pytest

from policies.learned import PolicyFileError, load_policy, save_policy


def write(path, dim=5, **meta):
    rng = np.random.default_rng(0)
    layers = [(rng.normal(size=(8, dim)), rng.normal(size=8)), (rng.normal(size=(6, 8)), rng.normal(size=6))]
    save_policy(
        path,
        layers,
        rng.normal(size=dim),
        rng.uniform(0.5, 2, dim),
        {"n_layers": 2, "obs_dim": dim, "activation": "tanh", **meta},
    )
    return layers


def test_round_trip_matches_a_plain_forward_pass(tmp_path):
    layers = write(tmp_path / "p.npz", name="tiny")
    pol = load_policy(tmp_path / "p.npz")
    x = np.arange(5.0)
    with np.load(tmp_path / "p.npz", allow_pickle=False) as z:
        h = np.clip((x - z["obs_mean"]) / np.sqrt(z["obs_var"] + 1e-8), -10, 10)
    h = np.tanh(layers[0][0].astype(np.float32) @ h + layers[0][1].astype(np.float32))
    out = layers[1][0].astype(np.float32) @ h + layers[1][1].astype(np.float32)
    assert pol.name == "tiny"
    assert np.allclose(pol.mlp(x), out, atol=1e-5)
    with pytest.raises(PolicyFileError, match=r"observation of shape \(5,\), expected \(55,\).*DragonFruitPick-v0"):
        pol.act(x)  # a header without env_id: trained on v0, whose observation has 55 values


def test_missing_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_policy(tmp_path / "none.npz")


@pytest.mark.parametrize("content", [b"", b"not a zip at all", b"PK\x03\x04garbage"])
def test_corrupt_files(tmp_path, content):
    (tmp_path / "bad.npz").write_bytes(content)
    with pytest.raises(PolicyFileError):
        load_policy(tmp_path / "bad.npz")


def test_pickled_npz_is_refused(tmp_path):
    np.savez(tmp_path / "evil.npz", meta=np.array([object()], dtype=object))
    with pytest.raises(PolicyFileError):
        load_policy(tmp_path / "evil.npz")


def test_shape_mismatch_is_refused(tmp_path):
    write(tmp_path / "p.npz", dim=5)
    with np.load(tmp_path / "p.npz") as z:
        arrays = dict(z)
    arrays["obs_mean"] = np.zeros(4)
    np.savez(tmp_path / "q.npz", **arrays)
    with pytest.raises(PolicyFileError, match="obs_dim"):
        load_policy(tmp_path / "q.npz")


def _v1_policy(tmp_path, **meta):
    from envs.observation import OBS_DIM_V1
    from policies.learned import layout_meta

    meta = {"env_id": "DragonFruitPick-v1", "obs_layout": layout_meta("v1"), **meta}
    write(tmp_path / "v1.npz", dim=OBS_DIM_V1, **meta)
    return load_policy(tmp_path / "v1.npz")


def test_the_file_records_its_env_and_refuses_another(tmp_path):
    from envs.picking import DragonFruitPickEnv, DragonFruitPickV1Env

    pol = _v1_policy(tmp_path)
    assert (pol.env_id, pol.env_version, pol.obs_dim) == ("DragonFruitPick-v1", "v1", 171)
    env = DragonFruitPickV1Env()
    obs, _ = env.reset(seed=0)
    pol.reset(env)
    assert np.all(np.abs(pol.act(obs)) <= 1)
    v0 = DragonFruitPickEnv()
    v0.reset(seed=0)
    with pytest.raises(PolicyFileError, match=r"trained on DragonFruitPick-v1, not DragonFruitPick-v0"):
        pol.reset(v0)


def test_an_unknown_env_or_layout_is_refused(tmp_path):
    write(tmp_path / "x.npz", env_id="CartPole-v1")
    with pytest.raises(PolicyFileError, match=r"trained on 'CartPole-v1', expected one of"):
        load_policy(tmp_path / "x.npz")
    with pytest.raises(PolicyFileError, match=r"observation layout is not DragonFruitPick-v1's"):
        _v1_policy(tmp_path, obs_layout=[["q", 6]])


def test_a_live_camera_file_reads_the_live_observation_and_names_a_bad_camera(tmp_path):
    from envs.observation import OBS_LAYOUT_LIVE
    from envs.picking import DragonFruitPickV1Env
    from policies.learned import layout_meta

    dim = sum(size for _, size, *_ in OBS_LAYOUT_LIVE)
    meta = {"env_id": "DragonFruitPick-v1", "obs_layout": layout_meta("v1", "live"), "detection": "live"}
    write(tmp_path / "live.npz", dim=dim, **meta)
    pol = load_policy(tmp_path / "live.npz")
    assert pol.obs_dim == dim == 177
    env = DragonFruitPickV1Env(detection="live")
    obs, _ = env.reset(seed=0)
    pol.reset(env)
    assert np.all(np.abs(pol.act(obs)) <= 1)
    reset_obs, _ = DragonFruitPickV1Env().reset(seed=0)
    with pytest.raises(PolicyFileError, match=r"shape \(171,\), expected \(177,\)"):
        pol.act(reset_obs)
    # the live layout recorded without its camera, or a camera that is not one
    write(tmp_path / "x.npz", dim=dim, **{**meta, "detection": "reset"})
    with pytest.raises(PolicyFileError, match=r"layout is not DragonFruitPick-v1's \(detection='reset'\)"):
        load_policy(tmp_path / "x.npz")
    write(tmp_path / "y.npz", dim=dim, **{**meta, "detection": "sideways"})
    with pytest.raises(PolicyFileError, match=r"'detection' = 'sideways', expected 'reset' or"):
        load_policy(tmp_path / "y.npz")
