"""DragonFruitPick-v0 keeps its behaviour: a few episodes (random actions and the scripted policy)
replay the values recorded on the commit before issue 13's refactor (data/v0_golden.json, written
by `digests()` on that commit); DragonFruitPick-v1 at its defaults replays those recorded before issue
16's options (data/v1_golden.json, `digests_v1()` on 8592db6). The tolerance only absorbs last-bit
differences between machines; on the recording machine the values were equal to the bit."""

import json
from pathlib import Path

import numpy as np

GOLDEN = Path(__file__).resolve().parent / "data" / "v0_golden.json"
#: DragonFruitPick-v1 with its default options, recorded by `digests_v1()` on 8592db6, the commit
#: before issue 16's living-orchard options (which must leave these defaults as they were)
GOLDEN_V1 = Path(__file__).resolve().parent / "data" / "v1_golden.json"
INFO_FLOATS = ("occlusion", "position_error", "axis_error", "roll_error", "energy", "time")
INFO_FLAGS = (
    "is_success",
    "collision",
    "hard_collision",
    "contact_steps",
    "contact_unseen",
    "camera_valid",
    "occlusion_bucket",
)


def _clearance_mask() -> np.ndarray:
    from envs.observation import CLEARANCE_GEOMS, OBS_DIM, obs_slice

    mask = np.zeros(OBS_DIM, bool)
    for g in CLEARANCE_GEOMS:
        mask[obs_slice(f"clearance_{g}")] = True
    return mask


#: The clearances come from MuJoCo's convex distance solver, exact only to its tolerance
#: (opt.ccd_tolerance, 1e-6 m per call): its last digits differ between CPUs (an AMD EPYC moved one
#: distance of the scripted clear episode by 1.4e-6 m, 4.7e-6 in the observation's scaling). Their
#: distances and unit directions are held to 1e-4: a direction to a point known to 2e-6 m, 2 cm away.
CLEARANCE = _clearance_mask()
CLEARANCE_ATOL = 1e-4


def _episode(env, seed, act, steps, on_reset=None):
    obs, info = env.reset(seed=seed)
    if on_reset is not None:
        on_reset(env)
    rec = {"obs": [obs.tolist()], "reward": [], "info": []}
    for t in range(steps):
        obs, r, term, trunc, info = env.step(act(obs, t))
        rec["reward"].append(r)
        if t % 5 == 4 or term or trunc:
            rec["obs"].append(obs.tolist())
        rec["info"].append(
            [float(info[k]) for k in INFO_FLOATS] + [info[k] for k in INFO_FLAGS] + [info["peak_torque"].tolist()]
        )
        if term or trunc:
            break
    return rec


def _random_and_scripted(env_cls, random_seeds, rng_base: int) -> tuple[dict, object]:
    """Random-action episodes (25 steps, actions from rng_base + seed) and scripted heavy scenes 3 and
    4 of env_cls at its defaults; also the scripted policy, for more episodes."""
    import envs  # noqa: F401
    from envs.config import PickConfig
    from policies.registry import make_policy

    out = {}
    env = env_cls()
    for seed in random_seeds:
        rng = np.random.default_rng(rng_base + seed)
        out[f"random_{seed}"] = _episode(env, seed, lambda obs, t: rng.uniform(-1.2, 1.2, 6), 25)
    env = env_cls(PickConfig(mix="heavy"))
    pol = make_policy("scripted")
    for seed in (3, 4):
        out[f"scripted_heavy_{seed}"] = _episode(env, seed, lambda obs, t: pol.act(obs), 150, on_reset=pol.reset)
    return out, pol


def digests() -> dict:
    """What the golden file holds: 3 random-action episodes and 3 scripted ones (only public API)."""
    from envs.config import PickConfig
    from envs.picking import DragonFruitPickEnv

    out, pol = _random_and_scripted(DragonFruitPickEnv, (0, 1, 2), 500)
    env = DragonFruitPickEnv(PickConfig(mix="clear"))
    out["scripted_clear_5"] = _episode(env, 5, lambda obs, t: pol.act(obs), 150, on_reset=pol.reset)
    return out


def digests_v1() -> dict:
    """What the v1 golden file holds: 2 random-action episodes and 2 scripted heavy ones at v1's defaults."""
    from envs.picking import DragonFruitPickV1Env

    return _random_and_scripted(DragonFruitPickV1Env, (0, 1), 700)[0]


def test_v1_defaults_replay_the_values_recorded_before_the_living_orchard():
    _replay(json.loads(GOLDEN_V1.read_text()), json.loads(json.dumps(digests_v1())))


def test_v0_replays_the_recorded_values():
    _replay(json.loads(GOLDEN.read_text()), json.loads(json.dumps(digests())))


def _replay(golden: dict, got: dict) -> None:
    assert sorted(got) == sorted(golden)
    for name, rec in golden.items():
        g = got[name]
        assert len(g["reward"]) == len(rec["reward"]), name
        np.testing.assert_allclose(g["reward"], rec["reward"], rtol=1e-7, atol=1e-9, err_msg=name)
        got_obs, rec_obs = np.array(g["obs"]), np.array(rec["obs"])
        clear = np.zeros(got_obs.shape[1], bool)  # v1's observation extends v0's: the clearances are in v0's part
        clear[: len(CLEARANCE)] = CLEARANCE
        np.testing.assert_allclose(got_obs[:, ~clear], rec_obs[:, ~clear], rtol=1e-6, atol=1e-7, err_msg=name)
        np.testing.assert_allclose(
            got_obs[:, clear], rec_obs[:, clear], rtol=0, atol=CLEARANCE_ATOL, err_msg=f"{name} clearances"
        )
        for a, b in zip(g["info"], rec["info"]):
            n = len(INFO_FLOATS)
            np.testing.assert_allclose(a[:n], b[:n], rtol=1e-7, atol=1e-9, err_msg=name)
            assert a[n:-1] == b[n:-1], name
            np.testing.assert_allclose(a[-1], b[-1], rtol=1e-7, atol=1e-9, err_msg=name)
