"""Ground floor of dragonpick: the paper's arm, the orchard scene and the picking environment.

`import envs` registers DragonFruitPick-v0 with Gymnasium (`gym.make`, and `gym.make_vec` with
vectorization_mode="vector_entry_point" for the batched envs.vector.DragonFruitPickVectorEnv).
"""

import os

# Headless machines render through EGL; MuJoCo reads this when it is first imported.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

import gymnasium as gym  # noqa: E402

ENV_ID = "DragonFruitPick-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="envs.picking:DragonFruitPickEnv",
        vector_entry_point="envs.vector:DragonFruitPickVectorEnv",
    )
