"""The env's reference (class docstring and docs/env.md) is what envs.reference generates, and what
it generates matches what the env does: observation layout, info keys, reward terms, config fields."""

import dataclasses
import inspect

import numpy as np
import pytest

from envs import reference as R
from envs.config import PickConfig, RewardConfig, VisionConfig
from envs.observation import OBS_DIM, OBS_LAYOUT, obs_slice
from envs.picking import INFO_KEYS, REWARD_TERMS, DragonFruitPickEnv
from envs.robot import params as P
from envs.task import RESET_OPTIONS


def test_docs_env_md_is_generated_from_the_code():
    assert R.DOC_PATH.read_text() == R.markdown(), "docs/env.md is stale: python -m envs.reference --write"


def test_class_docstring_is_the_reference():
    assert inspect.cleandoc(DragonFruitPickEnv.__doc__) == R.reference(), (
        "stale docstring: python -m envs.reference --write"
    )
    assert R.stale() == [] and R.main(["--check"]) == 0


def test_v1_reference_documents_its_observation():
    from envs.detections import N_NEAREST
    from envs.observation import OBS_DIM_V1, OBS_LAYOUT_V1
    from envs.picking import DragonFruitPickV1Env

    text = R.reference("v1")
    assert inspect.cleandoc(DragonFruitPickV1Env.__doc__) == text
    assert R.DOC_PATHS["v1"].read_text() == R.markdown("v1")
    assert f"({OBS_DIM_V1},), float32" in text and "| 55-62 | `fruit` |" in text
    assert f"| `branch{N_NEAREST - 1}` |" in text and len(OBS_LAYOUT_V1) == len(OBS_LAYOUT) + 1 + N_NEAREST


def test_every_config_field_is_in_the_reference_with_its_default():
    text = R.reference()
    for cls, prefix in ((PickConfig, ""), (VisionConfig, "vision."), (RewardConfig, "reward.")):
        for f in dataclasses.fields(cls):
            assert f"| `{prefix}{f.name}` |" in text, f.name
    assert "| `reward.potential_joint` | `0.5` |" in text and "| `vision.dropout_occlusion_gain` | `2` |" in text


def test_a_field_without_a_comment_is_refused():
    @dataclasses.dataclass
    class Bare:
        documented: float = 1.0  # m, a length
        bare: int = 2

    with pytest.raises(ValueError, match=r"Bare.bare has no comment"):
        R.field_docs(Bare)


def _env_with_a_step():
    env = DragonFruitPickEnv()
    _, reset_info = env.reset(seed=1)
    obs, _, _, _, info = env.step(np.full(6, 0.3))
    return env, obs, reset_info, info


def test_info_keys_and_reward_terms_are_the_tables():
    env, _, reset_info, info = _env_with_a_step()
    keys = [k for k, _, _ in INFO_KEYS]
    assert list(reset_info) == keys and list(info) == keys
    assert list(info["reward_terms"]) == [t for t, _, _ in REWARD_TERMS]
    for term, weight, _ in REWARD_TERMS:
        assert hasattr(env.config.reward, weight), weight


def test_observation_layout_indices_hold_what_they_say():
    env, obs, _, _ = _env_with_a_step()
    assert OBS_DIM == len(obs) == 55
    f32 = np.float32
    assert np.array_equal(obs[obs_slice("q")], env.q.astype(f32))
    assert np.array_equal(obs[obs_slice("qd")], (env.qd / P.V_MAX).astype(f32))
    assert np.array_equal(obs[obs_slice("target_lead")], (env.q_cmd - env.q).astype(f32))
    assert np.array_equal(obs[obs_slice("goal_error")], (env.camera_target.q - env.q).astype(f32))
    assert obs[obs_slice("time_left")][0] == f32(1 - 1 / env.config.max_steps)
    assert obs[obs_slice("camera")].tolist() == [float(env.camera.valid), min(env.camera.age, 10) / 10]
    roll = obs[obs_slice("roll")]
    assert abs(roll[0] ** 2 + roll[1] ** 2 - 1) < 1e-5
    assert obs_slice("clearance_bucket") == slice(50, 54) and [n for n, *_ in OBS_LAYOUT][-1] == "time_left"
    with pytest.raises(ValueError, match="no observation part 'z'"):
        obs_slice("z")


def test_reset_options_table_is_what_reset_accepts():
    names = [k for k, _, _ in RESET_OPTIONS]
    assert names == ["scene", "bucket", "detect_all"]
    assert all(f"| `{k}` |" in R.reference() for k in names)
