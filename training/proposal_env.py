"""The proposal as a one-step decision, for PPO: an episode is one scene whose straight line to the
goal the seen branches block; the observation is DragonFruitPick-v1's first one; the action is K
(via-point, switch) candidates (K x 7 values in [-1, 1], policies.via_decision.decode); the reward is
what the checked decision (policies.via_decision) gives: 0 if no candidate keeps clear, else
1 + time_weight * (T_REF - t) / T_REF for the chosen one's predicted time t [s] to rest on the goal,
halved where only the fallback margin is kept."""

from __future__ import annotations

from dataclasses import dataclass

import gymnasium as gym
import numpy as np

from envs.camera import ExactIK
from envs.config import PickConfig
from envs.picking import ENV_CLASSES
from policies.via_decision import ViaChecker, Zones, decode

#: Scenes drawn per reset before the env gives up on a mix that blocks no straight line.
MAX_DRAWS = 200
#: Predicted time [s] at which a clear decision earns 1 + 0 (faster earns more, slower less).
T_REF = 10.0


@dataclass
class BlockedScene:
    """A scene the straight line cannot solve: the first observation, start and goal joints, what the
    check keeps (policies.via_decision.Zones)."""

    seed: int
    obs: np.ndarray
    start: np.ndarray
    goal: np.ndarray
    zones: Zones


class SceneSource:
    """DragonFruitPick-v1 scenes and the decision's checker, built once: blocked(seed) is the scene of
    that env seed if the straight line to its exact IK goal meets a seen branch, else None. `world`:
    PickConfig fields of the orchard (envs.config.world_fields; None: v1's defaults), at `mix`."""

    def __init__(self, mix: str | dict = "obstructed", world: dict | None = None):
        self.mix = mix
        self.env = ENV_CLASSES["v1"](PickConfig.with_fields(world, {"mix": mix}))
        self.checker = ViaChecker(self.env.step_size, self.env.config.control_dt)
        self.ik = ExactIK(self.checker.scene.model)
        self.dt = self.env.config.control_dt

    def blocked(self, seed: int) -> BlockedScene | None:
        """The scene of `seed` if its straight line is blocked and its cut pose has an exact IK."""
        obs, _ = self.env.reset(seed=int(seed))
        cam = self.env.camera_target
        goal, exact = self.ik.solve_target(cam)
        if not exact:
            return None
        c = self.checker
        c.load(self.env)
        start = np.asarray(self.env.q_cmd, float).copy()
        zones = c.zones(start, goal)
        if c.clear(c.motion.predict(start, goal, goal, 0)[0], zones):
            return None
        return BlockedScene(int(seed), obs.copy(), start, goal, zones)

    def score(self, scene: BlockedScene, raw: np.ndarray, time_weight: float) -> tuple[float, bool, float]:
        """(reward, clear, predicted time [s], nan if none clear) of K raw candidates on a loaded scene,
        as the decision takes them: the full margin earns the whole reward, FALLBACK_MARGIN half."""
        vias, switches = decode(raw, scene.start, scene.goal)
        c = self.checker
        d = c.decide(scene.start, scene.goal, vias, switches)
        if not d.clear:
            return 0.0, False, float("nan")
        t = d.steps * self.dt
        tier = 1.0 if d.margin >= c.margin else 0.5
        return tier * (1.0 + time_weight * (T_REF - t) / T_REF), True, t


class ProposalEnv(gym.Env):
    """One-step episodes on blocked scenes drawn from seeds seed_base + U[0, 2^30) (module doc)."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        k: int = 8,
        mix: str | dict = "obstructed",
        seed_base: int = 20_000_000,
        time_weight: float = 1.0,
        world: dict | None = None,
    ):
        self.k, self.seed_base, self.time_weight = int(k), int(seed_base), float(time_weight)
        self.source = SceneSource(mix, world)
        self.observation_space = self.source.env.observation_space
        self.action_space = gym.spaces.Box(-1.0, 1.0, (7 * self.k,), np.float32)
        self.scene: BlockedScene | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """The next blocked scene: its first v1 observation."""
        super().reset(seed=seed)
        for _ in range(MAX_DRAWS):
            s = self.seed_base + int(self.np_random.integers(1 << 30))
            scene = self.source.blocked(s)
            if scene is not None:
                break
        else:
            raise RuntimeError(
                f"ProposalEnv: no blocked scene in {MAX_DRAWS} draws of mix {self.source.mix!r}; "
                "use a mix with partial or heavy scenes"
            )
        self.scene = scene
        return scene.obs.astype(np.float32), {"scene_seed": s}

    def step(self, action):
        """Score the K candidates (module doc); the episode ends."""
        if self.scene is None:
            raise RuntimeError("ProposalEnv: call reset() before step()")
        a = np.asarray(action, float)
        if a.shape != (7 * self.k,) or not np.all(np.isfinite(a)):
            raise ValueError(
                f"action of shape {a.shape} (finite: {np.all(np.isfinite(a))}), expected {7 * self.k} finite values"
            )
        reward, clear, t = self.source.score(self.scene, a, self.time_weight)
        obs = self.scene.obs.astype(np.float32)
        self.scene = None
        return obs, reward, True, False, {"clear": clear, "predicted_time": t}
