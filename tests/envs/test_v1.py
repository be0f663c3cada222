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


def _same_but_goal(a: np.ndarray, b: np.ndarray) -> bool:
    """v0's observation a against v1's first OBS_DIM values b: equal but for the camera's joint goal."""
    keep = np.ones(OBS_DIM, bool)
    keep[obs_slice("goal_error")] = False
    return np.array_equal(a[keep], b[:OBS_DIM][keep])


def test_v1_is_v0_with_the_exact_goal_and_the_detections():
    v0, v1 = DragonFruitPickEnv(), DragonFruitPickV1Env()
    rng = np.random.default_rng(2)
    for seed in (3, 4):
        a, _ = v0.reset(seed=seed, options={"bucket": "heavy"})
        b, _ = v1.reset(seed=seed, options={"bucket": "heavy"})
        assert b.shape == (OBS_DIM + FRUIT_SIZE + N_NEAREST * BRANCH_SIZE,) and _same_but_goal(a, b)
        for _ in range(40):
            act = rng.uniform(-1, 1, 6)
            a, ra, ta, tra, ia = v0.step(act)
            b, rb, tb, trb, ib = v1.step(act)
            assert _same_but_goal(a, b) and (ra, ta, tra) == (rb, tb, trb)  # the same scenes, draws and physics
            assert v1.observation_space.contains(b)


def test_v1_goal_is_the_exact_ik_of_the_camera_pose():
    """v0's first-order IK lands up to tens of mm off the camera's point; v1's is the exact IK of the
    episode's biased pose, first order in the per-step jitter only, and its J6 is the claw-equivalent
    nearest the arm's."""
    from envs.robot import kinematics as K
    from envs.robot import params as P

    errs = {"v0": [], "v1": []}
    for name, env in (("v0", DragonFruitPickEnv()), ("v1", DragonFruitPickV1Env())):
        rng = np.random.default_rng(0)
        for seed in range(40):
            obs, _ = env.reset(seed=seed)
            for _ in range(5):
                cam = env.camera_target
                errs[name].append(np.linalg.norm(K.fk_unchecked(cam.q)[:3, 3] - cam.point))
                if name == "v1":
                    goal = env.q + obs[obs_slice("goal_error")]
                    turn = (goal[5] - cam.q[5]) / (np.pi / 2)
                    assert abs(turn - round(turn)) < 1e-5 and P.JOINT_LOWER[5] <= goal[5] <= P.JOINT_UPPER[5]
                    assert abs(goal[5] - env.q[5]) <= np.pi / 4 + 1e-5 or abs(abs(goal[5]) - np.pi) < np.pi / 4
                obs, *_ = env.step(rng.uniform(-0.3, 0.3, 6))
    v0, v1 = np.array(errs["v0"]), np.array(errs["v1"])
    # here: v0 median 1.2 mm, max 12.6 mm; v1 0.09 mm and 2.2 mm (first order in the jitter only)
    assert np.median(v1) < 0.2 * np.median(v0) and np.max(v1) < 0.3 * np.max(v0)
    assert np.max(v1) < 5e-3  # m: here every biased pose has an exact IK within the joint ranges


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
