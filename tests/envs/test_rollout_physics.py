"""A control period as one mujoco.rollout call: the same physics, contacts and episodes as the
physics steps run one by one from Python with a contact callback."""

import mujoco
import numpy as np
import pytest

from envs.observation import CLEARANCE_MAX
from envs.picking import DragonFruitPickEnv
from envs.robot import load_model
from envs.robot import params as P
from envs.robot.controller import LowerController
from envs.scene.orchard import ARM_CONTACT_SLOTS
from envs.task import AmbiguousContacts


def _stepwise(env: DragonFruitPickEnv) -> DragonFruitPickEnv:
    """Force every period of env through the step-by-step path with its contact callback."""

    def undecided(sensordata):
        raise AmbiguousContacts("forced by the test")

    env.contacts.period = undecided
    return env


def _charge(env: DragonFruitPickEnv, seed: int, steps: int, gain: float = 3.0):
    """Full-speed joint moves toward the IK goal through a heavy scene: contacts, many hard."""
    obs, _ = env.reset(seed=seed, options={"bucket": "heavy"})
    out = [obs]
    for _ in range(steps):
        a = np.clip(gain * (env.true_target.q - env.q_cmd) / env.step_size, -1, 1)
        obs, r, te, tr, info = env.step(a)
        out.append((obs, r, te, tr, info["collision"], info["hard_collision"], info["contact_unseen"], info["energy"]))
        if te or tr:
            break
    return out


def _same(a, b) -> bool:
    if isinstance(a, tuple):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    return np.array_equal(a, b)


def test_rollout_periods_equal_stepwise_periods_with_contacts():
    fast, slow = DragonFruitPickEnv(), _stepwise(DragonFruitPickEnv())
    contacts = hard = 0
    for seed in range(12):
        a, b = _charge(fast, seed, 60), _charge(slow, seed, 60)
        assert len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b)), f"seed {seed} differs"
        contacts += sum(step[4] for step in a[1:])
        hard += sum(step[5] for step in a[1:])
    assert contacts > 0 and hard > 0, "the scenes must exercise the contact sensors"
    assert fast.stepwise_periods == 0 and slow.stepwise_periods > 0


def test_rollout_and_loop_give_the_same_physics_bit_for_bit():
    m = load_model()
    runs = []
    for loop in (False, True):
        ctrl = LowerController(m, mujoco.MjData(m))
        ctrl.reset(P.Q_PRE_PICK)
        energy = []
        for target in (P.Q_PICK, P.Q_PLACE, P.Q_PRE_PICK):
            ctrl.command(target)
            for _ in range(8):
                st = ctrl.advance(0.1, on_contact=(lambda: False) if loop else None)
                energy.append(st.energy)
                assert (st.sensordata is None) == loop
        runs.append((ctrl.data.qpos.copy(), ctrl.data.qvel.copy(), ctrl.data.qacc_warmstart.copy(), np.array(energy)))
    assert all(np.array_equal(x, y) for x, y in zip(*runs))


def test_rewind_undoes_a_period_exactly():
    m = load_model()
    ctrl = LowerController(m, mujoco.MjData(m))
    ctrl.reset(P.Q_PRE_PICK)
    ctrl.command(P.Q_PICK)
    ctrl.advance(0.3)
    before = (ctrl.data.qpos.copy(), ctrl.data.qvel.copy(), ctrl.t_seg, ctrl.time)
    first = ctrl.advance(0.1)
    after = ctrl.data.qpos.copy()
    ctrl.rewind()
    assert np.array_equal(ctrl.data.qpos, before[0]) and np.array_equal(ctrl.data.qvel, before[1])
    assert (ctrl.t_seg, ctrl.time) == before[2:]
    again = ctrl.advance(0.1, on_contact=lambda: False)  # the same period step by step
    assert np.array_equal(ctrl.data.qpos, after) and np.array_equal(again.energy, first.energy)
    with pytest.raises(RuntimeError, match="no rollout period"):
        ctrl.rewind()
        ctrl.rewind()


def _sensor_rows(env: DragonFruitPickEnv, slots: list[list[tuple[float, float]]], found: list[int]) -> np.ndarray:
    """Synthetic sensordata: per step the arm sensor's count and slots (normal, tangential force)."""
    c = env.contacts
    rows = np.zeros((len(slots), env.model.nsensordata))
    for k, (step, n) in enumerate(zip(slots, found)):
        rows[k, c._found] = n
        for s, (fn, ft) in enumerate(step):
            rows[k, c._found + 4 * s] = n
            rows[k, c._slot_force[s]] = (fn, ft, 0.0)
    return rows


def test_period_contact_verdicts_from_the_sensor_slots():
    env = DragonFruitPickEnv()
    env.reset(seed=0)
    c, thr = env.contacts, env.contacts.hard_force
    assert c.period(_sensor_rows(env, [[], []], [0, 0])) is None
    soft = c.period(_sensor_rows(env, [[(thr - 1, 0.0)], []], [1, 0]))
    assert soft is not None and not soft.hard and not soft.unseen
    assert c.period(_sensor_rows(env, [[], [(thr + 1, 0.0)]], [0, 1])).hard
    # more contacts than slots: decided when the smallest reported total force is at most the threshold
    full = [(thr - 5, 1.0)] * ARM_CONTACT_SLOTS
    assert not c.period(_sensor_rows(env, [full], [ARM_CONTACT_SLOTS + 2])).hard
    pushy = [(thr - 1, thr)] * ARM_CONTACT_SLOTS  # totals above the threshold, normals below it
    assert not c.period(_sensor_rows(env, [pushy], [ARM_CONTACT_SLOTS])).hard  # all reported: decided
    with pytest.raises(AmbiguousContacts):
        c.period(_sensor_rows(env, [pushy], [ARM_CONTACT_SLOTS + 1]))
    # a touched branch the camera did not detect
    rows = _sensor_rows(env, [[(1.0, 0.0)]], [1])
    unseen = int(np.flatnonzero(~c.seen_branch)[0])
    rows[0, c._branch_found[unseen]] = 1
    assert c.period(rows).unseen


def test_clearance_culling_equals_every_pair_measured():
    env = DragonFruitPickEnv()
    ob = env.observer
    m, d = env.model, env.data
    rng = np.random.default_rng(3)
    checked = near = 0
    fromto = np.zeros(6)
    for seed in range(6):
        env.reset(seed=seed, options={"bucket": "heavy", "detect_all": True})
        visible = env._episode.visible
        for _ in range(15):
            q = np.clip(env.true_target.q + rng.normal(0, 0.25, 6), P.JOINT_LOWER, P.JOINT_UPPER)
            d.qpos[:6] = q
            mujoco.mj_kinematics(m, d)
            got = ob.clearances(visible).reshape(-1, 4)
            for i, ga in enumerate(ob.clear_geoms):  # the reference: every pair, in order
                best, row = CLEARANCE_MAX, np.array([CLEARANCE_MAX, 0, 0, 0])
                for gb in visible:
                    dist = mujoco.mj_geomDistance(m, d, int(ga), int(gb), best, fromto)
                    if dist < best:
                        best = dist
                        vec = fromto[3:] - fromto[:3]
                        n = np.linalg.norm(vec)
                        row = np.array([dist, *(vec / n if n > 1e-9 else np.zeros(3))])
                assert np.array_equal(got[i], row)
                near += best < CLEARANCE_MAX
                checked += 1
    assert near > checked // 4  # many links were near a branch
