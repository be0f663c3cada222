"""DragonFruitPick-v1: v0's episodes with the camera's detections (the fruit and the nearest cladodes)
appended to the observation, as the layout table says."""

import gymnasium as gym
import numpy as np

import envs  # noqa: F401  (registers the ids)
from envs.detections import BRANCH_SIZE, FRUIT_SIZE, N_NEAREST
from envs.observation import OBS_DIM, OBS_LAYOUT_V1, obs_slice
from envs.picking import DragonFruitPickEnv, DragonFruitPickV1Env
from envs.scene.orchard import WING_THICKNESS
from envs.scene.sampler import BASE


def test_v1_is_v0_plus_the_detections():
    v0, v1 = DragonFruitPickEnv(), DragonFruitPickV1Env()
    rng = np.random.default_rng(2)
    for seed in (3, 4):
        a, _ = v0.reset(seed=seed, options={"bucket": "heavy"})
        b, _ = v1.reset(seed=seed, options={"bucket": "heavy"})
        assert b.shape == (OBS_DIM + FRUIT_SIZE + N_NEAREST * BRANCH_SIZE,) and np.array_equal(a, b[:OBS_DIM])
        for _ in range(40):
            act = rng.uniform(-1, 1, 6)
            a, ra, ta, tra, ia = v0.step(act)
            b, rb, tb, trb, ib = v1.step(act)
            assert np.array_equal(a, b[:OBS_DIM]) and (ra, ta, tra) == (rb, tb, trb)
            assert v1.observation_space.contains(b)


def _distance(branch, points):
    s, e = branch.start - BASE, branch.end() - BASE
    seg = e - s
    t = np.clip((points - s) @ seg / (seg @ seg), 0, 1)
    return np.min(np.linalg.norm(points - (s + t[:, None] * seg), axis=1))


def test_detection_features_hold_what_the_layout_says():
    env = DragonFruitPickV1Env()
    checked = 0
    for seed in range(8):
        obs, _ = env.reset(seed=seed, options={"bucket": "heavy"})
        seen = env.seen_layout()
        tcp = env._tcp()[:3, 3]
        f = seen.fruit
        fruit = obs[obs_slice("fruit", OBS_LAYOUT_V1)]
        centre = f.cut_point + f.axis * (f.length / 2 - f.embed) - BASE
        np.testing.assert_allclose(fruit, np.r_[centre - tcp, f.axis, f.radius, f.length], atol=1e-6)
        arm = np.vstack([env.data.geom_xpos[env.observer.clear_geoms] - BASE, tcp])
        order = sorted(range(len(seen.branches)), key=lambda b: _distance(seen.branches[b], arm))
        for slot in range(N_NEAREST):
            x = obs[obs_slice(f"branch{slot}", OBS_LAYOUT_V1)]
            if slot >= len(order):
                assert not x.any()  # zero-padded, presence 0
                continue
            b = seen.branches[order[slot]]
            s, e = b.start - BASE, b.end() - BASE
            want = np.r_[1.0, s - tcp, e - tcp, s, e, b.wing0, b.wing_width, WING_THICKNESS]
            np.testing.assert_allclose(x, want, atol=1e-6)
            checked += 1
    assert checked >= 8  # the heavy scenes detected branches


def test_v1_through_gymnasium_and_make_vec():
    env = gym.make("DragonFruitPick-v1")
    obs, _ = env.reset(seed=1)
    assert obs.shape == (171,) and env.unwrapped.version == "v1"
    vec = gym.make_vec("DragonFruitPick-v1", num_envs=2, vectorization_mode="vector_entry_point", num_threads=1)
    vobs, _ = vec.reset(seed=1)
    assert np.array_equal(vobs[0], obs)
    vec.close()
