"""Ground floor of dragonpick: the paper's arm, the orchard scene and the picking environment.

`import envs` registers DragonFruitPick-v0 with Gymnasium.
"""

import gymnasium as gym

ENV_ID = "DragonFruitPick-v0"

if ENV_ID not in gym.registry:
    gym.register(id=ENV_ID, entry_point="envs.picking:DragonFruitPickEnv")
