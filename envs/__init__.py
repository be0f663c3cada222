"""Ground floor of dragonpick: the paper's arm, the orchard scene and the picking environment.

`import envs` registers DragonFruitPick-v0 with Gymnasium (`gym.make`, and `gym.make_vec` with
vectorization_mode="vector_entry_point" for the batched envs.vector.DragonFruitPickVectorEnv).
"""

import os

# Headless machines render through EGL; MuJoCo reads this when it is first imported.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import warnings  # noqa: E402

import gymnasium as gym  # noqa: E402

# gym.make warns that a -v0 id is "out of date" once a -v1 is registered; v0 is not deprecated here:
# it is the env of the shipped policies and reports, v1 another observation (docs/env_v1.md).
warnings.filterwarnings("ignore", message=r".*DragonFruitPick-v0 is out of date.*")

ENV_ID = "DragonFruitPick-v0"
#: Each registered version: (env id, entry point). v1 adds the camera's detections to the observation.
ENV_IDS = {"v0": ENV_ID, "v1": "DragonFruitPick-v1"}
_SUFFIX = {"v0": "", "v1": "V1"}

from envs.config import PickConfig  # noqa: E402

# Keyword arguments of gym.make / gym.make_vec are PickConfig fields (`mix="heavy"`, `vision={...}`).
# max_episode_steps is the env's own horizon, `max_steps`: Gymnasium's TimeLimit cuts at the same step.
for _version, _id in ENV_IDS.items():
    if _id not in gym.registry:
        gym.register(
            id=_id,
            entry_point=f"envs.picking:DragonFruitPick{_SUFFIX[_version]}Env",
            vector_entry_point=f"envs.vector:DragonFruitPick{_SUFFIX[_version]}VectorEnv",
            max_episode_steps=PickConfig.max_steps,
        )
