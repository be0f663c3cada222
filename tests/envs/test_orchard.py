"""The orchard scene's collision model: branches moved and resized at reset collide where they are."""

import numpy as np

from envs.config import PickConfig
from envs.picking import DragonFruitPickEnv
from envs.robot import params as P


def test_contacts_found_wherever_arm_and_branch_overlap():
    # Exact geom distances (mj_geomDistance) against the collision pipeline over random arm
    # configurations: every overlap deeper than 2 mm must produce a contact.
    env = DragonFruitPickEnv(PickConfig(mix="heavy"))
    h, d = env.handles, env.data
    rng = np.random.default_rng(0)
    overlaps, missed = 0, []
    for seed in range(10):
        env.reset(seed=seed)
        branches = range(len(env.scene.layout.branches))
        for q in rng.uniform(P.JOINT_LOWER, P.JOINT_UPPER, size=(200, 6)):
            depth = h.clearance(d, q, branches, 0.05)
            if depth < -0.002:
                overlaps += 1
                if not h.arm_touches_world(d, q):
                    missed.append((seed, np.round(q, 3).tolist(), round(depth, 4)))
    assert overlaps >= 20, f"only {overlaps} overlapping configurations sampled"
    assert not missed, f"{len(missed)} of {overlaps} overlaps without a contact, e.g. {missed[0]}"
