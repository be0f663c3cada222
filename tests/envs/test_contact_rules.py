"""The contact rules (PickConfig.contact, issue 16 item 4) on real MuJoCo physics: "strict" (v0's)
and "gentle" (a cladode may be pushed up to bruise_force freely; a harder push, a bruise, blocks success
and pays; touching the fruit ends the episode), and
info["branch_force_peak"], the same from a control period's contact sensors as from the physics steps
one by one; a probe recomputes every step's contact forces with mj_contactForce on the step-by-step
path, independently of envs.task."""

import dataclasses

import gymnasium as gym
import mujoco
import numpy as np
import pytest

from envs.config import PickConfig
from envs.scene.orchard import ARM_CONTACT_SLOTS
from envs.task import AmbiguousContacts

LIVING = {"branches": "compliant"}
CFG = PickConfig()  # the defaults: hard_contact_force 40 N, bruise_force 15 N and the reward weights
W = CFG.reward


class Probe:
    """Forces env through the step-by-step path and records, after every physics step with contacts,
    each arm contact as (kind, normal force [N]): kind "branch", "fruit" or "other", from the body
    names; the arm is the bodies link1-link6."""

    def __init__(self, env):
        u = env.unwrapped
        self.m, self.d = u.model, u.data
        body = [mujoco.mj_id2name(self.m, mujoco.mjtObj.mjOBJ_BODY, int(b)) for b in self.m.geom_bodyid]
        self.arm = np.array([b in {f"link{i}" for i in range(1, 7)} for b in body])
        self.kind = ["branch" if b.startswith("branch") else "fruit" if b == "fruit" else "other" for b in body]
        self.period: list[list[tuple[str, float]]] = []  # the current control period's steps
        check = u._check_contacts

        def recorded():
            self._record()
            return check()

        def undecided(sensordata):
            raise AmbiguousContacts("the probe runs every period step by step")

        u._check_contacts = recorded
        u.contacts.period = undecided

    def _record(self) -> None:
        m, d, f = self.m, self.d, np.zeros(6)
        step = []
        for i in range(d.ncon):
            g1, g2 = int(d.contact.geom1[i]), int(d.contact.geom2[i])
            if self.arm[g1] == self.arm[g2]:
                continue
            mujoco.mj_contactForce(m, d, i, f)
            step.append((self.kind[g2 if self.arm[g1] else g1], float(f[0])))
        self.period.append(step)

    def branch_force(self) -> float:
        """The period's largest normal force on a cladode (0 without one)."""
        return max((fn for step in self.period for kind, fn in step if kind == "branch"), default=0.0)

    def kinds(self) -> set[str]:
        return {kind for step in self.period for kind, _ in step}

    def max_force(self) -> float:
        return max((fn for step in self.period for _, fn in step), default=0.0)


def _toward(env, q_target=None):
    """Straight toward the target joints (the true cut pose's by default) at up to full speed."""
    u = env.unwrapped
    q = u.true_target.q if q_target is None else q_target
    return np.clip((q - u.q_cmd) / u.step_size, -1, 1)


def _episode(env, seed=None, options=None, steps=150, q_target=None, probe=None):
    """Per step: (obs, reward, terminated, truncated, info) and, with a probe, its period record."""
    env.reset(seed=seed, options=options)
    out = []
    for _ in range(steps):
        if probe is not None:
            probe.period = []
        step = env.step(_toward(env, q_target))
        out.append((step, probe and (probe.branch_force(), probe.kinds(), probe.max_force())))
        if step[2] or step[3]:
            break
    return out


def _same(a, b) -> bool:
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return np.array_equal(a, b)


def _both_paths(seed=None, options=None, steps=150, q_target=None, **config):
    """The episode from the sensors (fast) and step by step with the probe (slow): equal to the bit,
    branch_force_peak the running maximum of the probe's forces. The slow run's steps."""
    fast = gym.make("DragonFruitPick-v1", **config)
    slow = gym.make("DragonFruitPick-v1", **config)
    probe = Probe(slow)
    a = _episode(fast, seed, options, steps, q_target)
    b = _episode(slow, seed, options, steps, q_target, probe)
    assert len(a) == len(b)
    peak = 0.0
    for (sa, _), (sb, (force, _, _)) in zip(a, b):
        assert _same(sa, sb)
        peak = max(peak, force)
        assert sb[4]["branch_force_peak"] == peak  # exact: the same numbers as mj_contactForce's
    assert fast.unwrapped.stepwise_periods == 0, "the sensors decided every period"
    assert slow.unwrapped.stepwise_periods == len(b)
    return b


def test_gentle_push_below_bruise_is_free_and_success_can_follow():
    gentle = _both_paths(4, {"bucket": "heavy"}, contact="gentle", **LIVING)
    cfg = gym.make("DragonFruitPick-v1", contact="gentle", **LIVING).unwrapped.config
    pushes = [(step, rec) for step, rec in gentle[:-1] if rec[0] > 0]
    assert len(pushes) > 3
    for (_, _, term, _, info), (force, kinds, _) in pushes:
        assert kinds == {"branch"} and 0 < force <= cfg.bruise_force
        assert info["collision"] and not info["hard_collision"] and not info["contact_blocks"] and not term
        assert info["reward_terms"]["collision"] == 0.0 and info["reward_terms"]["hard_collision"] == 0.0
    (_, _, term, _, info), (force, _, _) = gentle[-1]
    assert term and info["is_success"] and force > 0, "success in a period with a gentle push"
    assert info["reward_terms"]["success"] == cfg.reward.success and info["branch_force_peak"] <= cfg.bruise_force
    # the same period under the strict rule: the contact blocks success and pays
    strict = _episode(gym.make("DragonFruitPick-v1", **LIVING), 4, {"bucket": "heavy"}, steps=len(gentle))
    assert len(strict) == len(gentle) and not any(s[0][2] for s in strict)
    info = strict[-1][0][4]
    assert info["collision"] and info["contact_blocks"] and not info["is_success"]
    assert info["reward_terms"]["collision"] == cfg.reward.collision


def test_a_gentle_push_above_bruise_blocks_and_pays_but_goes_on():
    """A bruise (a push between bruise_force and hard_contact_force) is not an allowed push: the period
    cannot succeed and pays reward.collision, but the episode goes on; branch_force_peak keeps it."""
    gentle = _both_paths(0, {"bucket": "heavy"}, contact="gentle", **LIVING)
    cfg = gym.make("DragonFruitPick-v1", contact="gentle", **LIVING).unwrapped.config
    bruises = [k for k, (_, (force, _, top)) in enumerate(gentle) if force > cfg.bruise_force and top <= 40.0]
    assert bruises, "seed 0 heavy bruises a cladode on the straight approach"
    k = bruises[0]
    (_, reward, term, _, info), (force, kinds, _) = gentle[k]
    assert cfg.bruise_force < force < cfg.hard_contact_force and kinds == {"branch"}
    assert not term and not info["hard_collision"] and not info["is_success"] and info["branch_force_peak"] == force
    assert info["contact_blocks"]  # what eval's failure reason reads, whatever the reward weights
    terms = info["reward_terms"]
    assert terms["collision"] == cfg.reward.collision and terms["hard_collision"] == 0.0
    assert reward == sum(terms.values())
    assert len(gentle) > k + 1  # it went on
    assert all(step[4]["branch_force_peak"] >= force for step, _ in gentle[k:])


def _fruit_scene(env, seed: int, yaw: float = 0.3):
    """A clear scene whose fruit is moved to where the forearm will be once J1 has turned by `yaw`
    from the start, its parent cladode (the only branch) standing up from 0.3 m above it, out of the
    arm's way: the forearm, not link 6, runs into the fruit."""
    u = env.unwrapped
    env.reset(seed=seed, options={"bucket": "none"})
    scene, lay = u.scene, u.scene.layout
    q_touch = scene.q_start + np.array([yaw, 0, 0, 0, 0, 0])
    d = mujoco.MjData(u.model)
    d.qpos[:6] = q_touch
    mujoco.mj_kinematics(u.model, d)
    forearm = d.geom_xpos[mujoco.mj_name2id(u.model, mujoco.mjtObj.mjOBJ_GEOM, "forearm")]
    f = lay.fruit
    cut = f.cut_point + forearm - (f.cut_point + f.axis * (f.length / 2 - f.embed))
    up, across = np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0])
    parent = dataclasses.replace(lay.branches[0], start=cut + 0.3 * up, direction=up, wing0=across)
    layout = dataclasses.replace(lay, fruit=dataclasses.replace(f, cut_point=cut), branches=(parent,))
    return dataclasses.replace(scene, layout=layout), q_touch


@pytest.mark.parametrize("seed, yaw", [(0, 0.3), (1, -0.3), (2, 0.3)])
def test_touching_the_fruit_ends_a_gentle_episode(seed, yaw):
    # cladode pushes cannot end it (bruise and hard limits out of reach): only the fruit can
    limits = {"hard_contact_force": 1e5, "bruise_force": 1e5}
    scene, q_touch = _fruit_scene(gym.make("DragonFruitPick-v1", **LIVING), seed, yaw)
    gentle = _both_paths(seed, {"scene": scene}, 40, q_touch, contact="gentle", **LIVING, **limits)
    (_, _, term, _, info), (_, kinds, _) = gentle[-1]
    assert len(gentle) > 1 and "fruit" in kinds and not any(rec[1] for _, rec in gentle[:-1]), "the fruit first"
    assert term and info["hard_collision"] and info["fruit_contact"] and not info["is_success"]
    assert info["reward_terms"]["hard_collision"] == W.hard_collision
    assert not any(step[4]["fruit_contact"] for step, _ in gentle[:-1])
    # strict: touching the fruit is a contact like any other
    strict = _both_paths(seed, {"scene": scene}, len(gentle) + 2, q_touch, **LIVING, **limits)
    assert len(strict) == len(gentle) + 2
    (_, _, term, _, info), _ = strict[len(gentle) - 1]
    assert info["fruit_contact"] and info["collision"] and not info["hard_collision"] and not term


@pytest.mark.parametrize("config", [{}, LIVING, {"contact": "gentle"}])
def test_branch_force_peak_and_the_strict_rule_on_both_paths(config):
    """v1's default (rigid, strict), compliant-strict and rigid-gentle: branch_force_peak is exact on
    both paths; under strict every contact blocks success and pays, one above hard_contact_force ends."""
    hard = pushes = 0
    gentle = config.get("contact") == "gentle"
    for seed in range(4):
        for step, (force, kinds, top) in _both_paths(seed, {"bucket": "heavy"}, 60, **config):
            _, _, term, _, info = step
            assert info["collision"] == bool(kinds)
            if gentle:
                ends = top > CFG.hard_contact_force or "fruit" in kinds
                blocks = ends or force > CFG.bruise_force or bool(kinds - {"branch"})
            else:
                ends, blocks = top > CFG.hard_contact_force, bool(kinds)
            assert info["hard_collision"] == ends and term == (ends or info["is_success"])
            assert info["reward_terms"]["collision"] == (W.collision if blocks else 0.0)
            assert info["reward_terms"]["hard_collision"] == (W.hard_collision if ends else 0.0)
            assert not (info["is_success"] and blocks)
            hard += ends
            pushes += force > 0
    assert hard > 0 and pushes > 3


def test_strict_keeps_the_golden_rewards():
    """v0's recorded episodes (tests/envs/data/v0_golden.json) give the same rewards and contact flags."""
    import json

    from test_v0_golden import GOLDEN, INFO_FLAGS, INFO_FLOATS, digests

    golden, got = json.loads(GOLDEN.read_text()), digests()
    n = len(INFO_FLOATS)
    for name, rec in golden.items():
        np.testing.assert_allclose(got[name]["reward"], rec["reward"], rtol=1e-7, atol=1e-9, err_msg=name)
        flags = [INFO_FLAGS.index(k) for k in ("collision", "hard_collision", "contact_steps", "is_success")]
        for a, b in zip(got[name]["info"], rec["info"]):
            assert [a[n + i] for i in flags] == [b[n + i] for i in flags], name


# -- the sensor path's decisions on synthetic rows -----------------------------------------------------
def _rows(contacts, slots, counts):
    """Sensordata of one step: the arm sensor's count and slots ((normal, tangential) forces), the
    contact counts per branch (`counts`: {branch: n}) and on the fruit (key "fruit")."""
    c = contacts
    row = np.zeros((1, c.model.nsensordata))
    n = sum(counts.values())
    for s, (fn, ft) in enumerate(slots[:ARM_CONTACT_SLOTS]):
        row[0, c._found + 4 * s] = n
        row[0, c._slot_force[s]] = (fn, ft, 0.0)
    row[0, c._found] = n
    for key, k in counts.items():
        if key == "fruit":
            row[0, c._fruit_found] = k
        elif key != "other":
            row[0, c._branch_found[key]] = k
    return row


@pytest.fixture(scope="module")
def gentle_contacts():
    env = gym.make("DragonFruitPick-v1", contact="gentle", **LIVING).unwrapped
    env.reset(seed=0)
    env.contacts.seen_branch[:] = True
    return env.contacts


def test_period_branch_force_from_the_slots(gentle_contacts):
    c = gentle_contacts
    c.gentle = False
    try:
        assert c.period(_rows(c, [(12.0, 1.0), (3.0, 0.5)], {0: 1, 2: 1})).branch_force == 12.0
        # a slot that may be the ground's: the peak is 12 or 3
        with pytest.raises(AmbiguousContacts):
            c.period(_rows(c, [(12.0, 1.0), (3.0, 0.5)], {0: 1, "other": 1}))
        both = _rows(c, [(7.0, 1.0), (7.0, 1.0)], {0: 1, "other": 1})  # either way 7
        assert c.period(both).branch_force == 7.0 and c.period(both).blocks
        assert c.period(_rows(c, [(9.0, 0.0)], {"other": 1})).branch_force == 0.0
        # more contacts than slots: an unreported one pushes at most the smallest reported total
        slots = [(20.0, 1.0), (5.0, 1.0), (4.0, 1.0), (4.0, 1.0)]
        assert c.period(_rows(c, slots, {1: ARM_CONTACT_SLOTS + 2})).branch_force == 20.0
        with pytest.raises(AmbiguousContacts):
            c.period(_rows(c, [(5.0, 4.0)] * ARM_CONTACT_SLOTS, {1: ARM_CONTACT_SLOTS + 1}))
        # steps of a period: the largest; a step that cannot exceed it does not need deciding
        rows = np.concatenate(
            [_rows(c, [(20.0, 0.0)], {0: 1}), _rows(c, [(12.0, 1.0), (3.0, 0.5)], {0: 1, "other": 1})]
        )
        assert c.period(rows).branch_force == 20.0
    finally:
        c.gentle = True


def test_period_gentle_verdicts(gentle_contacts):
    c = gentle_contacts
    soft = c.period(_rows(c, [(c.bruise_force, 1.0)], {0: 1}))
    assert not soft.hard and not soft.blocks and soft.branch_force == c.bruise_force  # at the limit: allowed
    bruised = c.period(_rows(c, [(c.bruise_force + 0.1, 1.0)], {0: 1}))
    assert not bruised.hard and bruised.blocks  # a bruise: blocks and pays, the episode goes on
    fruit = c.period(_rows(c, [(0.5, 0.0)], {"fruit": 1}))
    assert fruit.hard and fruit.fruit and fruit.branch_force == 0.0
    other = c.period(_rows(c, [(20.0, 1.0)], {"other": 1}))  # the ground or the row: as strict
    assert other.blocks and not other.hard
    assert c.period(_rows(c, [(41.0, 1.0)], {"other": 1})).hard
    assert c.period(_rows(c, [], {})) is None
