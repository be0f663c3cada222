"""The predicted motion of a via-point decision is the one the env's lower controller runs: the same
setpoints at every control step (the re-plan rule and the joint-target step included) and the same
arrival, so checking the prediction checks the motion."""

import numpy as np
import pytest

from envs.picking import DragonFruitPickV1Env
from envs.robot import params as P
from policies.base import toward
from policies.via_motion import MAX_SWITCH, SAMPLES_PER_STEP, MotionModel, switch_steps


@pytest.mark.parametrize("switch", [0, 4, 11, 45])
def test_prediction_is_the_controllers_setpoints(switch):
    env = DragonFruitPickV1Env()
    env.reset(seed=switch, options={"bucket": "none"})
    start, goal = env.q_cmd.copy(), np.asarray(env.camera_target.q, float)
    via = 0.5 * (start + goal) + np.random.default_rng(switch).uniform(-0.3, 0.3, 6) * [1, 0.1, 1, 1, 1, 1]
    via = np.clip(via, P.JOINT_LOWER, P.JOINT_UPPER)
    model = MotionModel(env.step_size, env.config.control_dt)
    samples, steps = model.predict(start, via, goal, switch)
    assert steps <= model.max_steps and len(samples) == steps * SAMPLES_PER_STEP
    for k in range(steps):
        env.step(toward(via if k < switch else goal, env.q_cmd, env.step_size))
        setpoint, _ = env.controller.setpoint()
        np.testing.assert_allclose(setpoint, samples[(k + 1) * SAMPLES_PER_STEP - 1], atol=1e-12)
        assert np.abs(env.controller.q - setpoint).max() < 0.005  # the servos track it within 5 mrad
    assert env.controller.idle and np.array_equal(env.controller.setpoint()[0], goal)


def test_blending_is_faster_than_stopping_on_the_via_point():
    m = MotionModel(np.array([0.1, 0.03, 0.1, 0.1, 0.1, 0.1]))
    start, via, goal = np.zeros(6), np.full(6, 0.5), np.full(6, -0.2)
    start[1] = via[1] = goal[1] = 0.3
    stop = m.steps(start, via, goal, MAX_SWITCH)
    assert m.steps(start, via, goal, 8) < stop - 10  # a second or more
    assert m.steps(start, goal, goal, 0) < m.steps(start, via, goal, 8)


def test_switch_steps_and_bad_step_size():
    assert list(switch_steps(np.array([0.0, 0.5, 1.0, -3, 7]))) == [1, 30, MAX_SWITCH, 1, MAX_SWITCH]
    with pytest.raises(ValueError, match="step_size = .*expected 6 positive joint steps"):
        MotionModel(np.array([0.1, 0.0, 0.1, 0.1, 0.1, 0.1]))
