"""The planner-free via-point baseline: straight where the seen branches leave the line clear, else
the fastest clear one of K uniform via-points, reproducible per episode seed, and no OMPL."""

import subprocess
import sys

import numpy as np
import pytest

from envs.picking import DragonFruitPickEnv
from policies.base import seed_episode
from policies.registry import make_policy
from policies.seen_scene import MARGIN
from policies.viapoint import CHECK_STEP, ViaPointPolicy


def _episode(policy, env, seed, bucket):
    obs, _ = env.reset(seed=seed, options={"bucket": bucket})
    seed_episode(policy, seed)
    policy.reset(env)
    path = [p.copy() for p in policy.path]
    done = False
    while not done:
        obs, _, te, tr, info = env.step(policy.act(obs))
        done = te or tr
    return path, policy.stats(), info


def test_straight_when_clear_via_when_blocked_and_the_path_is_checked():
    env, pol = DragonFruitPickEnv(), ViaPointPolicy(k=64)
    _, stats, info = _episode(pol, env, 3, "none")
    assert stats["straight"] and not stats["via"] and info["is_success"]
    vias = 0
    for seed in range(6):
        path, stats, info = _episode(pol, env, seed, "heavy")
        if stats["via"]:
            vias += 1
            assert len(path) == 3
            m = stats["margin"]
            assert all(pol.scene.segment_clear(a, b, m, CHECK_STEP) for a, b in zip(path, path[1:]))
            assert not pol.scene.segment_clear(path[0], path[2], m, CHECK_STEP)  # the line was blocked
    assert vias >= 3


def test_episodes_repeat_with_their_seed():
    env = DragonFruitPickEnv()
    a = _episode(ViaPointPolicy(k=16), env, 5, "heavy")
    b = _episode(ViaPointPolicy(k=16, seed=99), env, 5, "heavy")  # seed_episode overrides the seed
    assert all(np.array_equal(x, y) for x, y in zip(a[0], b[0])) and a[2]["time"] == b[2]["time"]


def test_registry_names_and_bad_k():
    pol = make_policy("via_random8")
    assert isinstance(pol, ViaPointPolicy) and pol.name == "via_random8" and pol.k == 8 and pol.margin == MARGIN
    with pytest.raises(ValueError, match="k = 0, expected an integer >= 1"):
        ViaPointPolicy(k=0)


def test_runs_without_ompl():
    code = (
        "import sys; sys.modules['ompl'] = None\n"
        "from envs.picking import DragonFruitPickEnv\n"
        "from policies.registry import make_policy\n"
        "env = DragonFruitPickEnv(); env.reset(seed=1, options={'bucket': 'heavy'})\n"
        "p = make_policy('via_random8'); p.reset(env); env.step(p.act(None))\n"
        "assert 'ompl' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr
