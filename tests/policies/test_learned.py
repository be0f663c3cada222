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
    assert np.all(np.abs(pol.act(x)) <= 1)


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
