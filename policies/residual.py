"""A learned residual on top of the RRT-Connect path follower.

The planner (which the paper's host already ran, Sec. 5.1) gives a base action toward its next
waypoint; the network sees the observation plus that waypoint and the base action, and adds a
bounded correction. Training and deployment both compose actions here, so they cannot drift apart.
`ResidualSpec` (stored in the policy file) sets the planner's corner rule and three guards: a shield
that drops a correction whose joint target comes closer to a seen branch than a margin, no
correction while the planner settles on a corner it may not cut, and a goal zone where the planner
finishes alone. With the strict corner rule and a zero correction the composition is the baseline.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from envs.config import check_number
from envs.observation import OBS_DIM
from envs.task import OBS_BOUND, joint_target
from policies.base import RobotView
from policies.planner import CORNER_RULES, MAX_PLANS, RRTConnectPolicy

#: observation + (next waypoint - q) + base action (+ (the waypoint after it - q) with lookahead)
AUG_DIM = OBS_DIM + 12
#: The first residual policies' corner rule (files without corner fields in their header)
CORNER_TOL, CORNER_SPEED, _ = CORNER_RULES["loose"]


@dataclass(frozen=True)
class ResidualSpec:
    """How the correction is composed with the planner's action; stored in the policy file."""

    scale: float = 0.5  # largest correction, as a fraction of the joint-target step
    corner_tol: float = CORNER_TOL
    corner_speed: float = CORNER_SPEED
    corner_check: float = 0.0  # m; > 0: a corner is cut only if the line to the next waypoint keeps it
    shield_margin: float = 0.0  # m; 0 turns the shield off
    #: the network also sees the waypoint after the next (where to head once a corner is reached)
    lookahead: bool = False
    #: on the last piece, closer than this to the planned goal [rad, m; largest joint], the base
    #: acts alone: a steady correction c would hold the joint target 0.1 * scale * c off the goal
    goal_zone: float = 0.0
    #: RRT-Connect attempts per episode, the fastest path kept (MoveIt's num_planning_attempts)
    plans: int = 1

    def validate(self) -> "ResidualSpec":
        """Check every field; returns self, ValueError naming the bad one."""
        check_number("residual_scale", self.scale, 0.0, 2.0, lo_open=True)
        check_number("residual_corner_tol", self.corner_tol, 0.0, 0.5, lo_open=True)
        check_number("residual_corner_speed", self.corner_speed, 0.0, 5.0, lo_open=True)
        check_number("residual_corner_check", self.corner_check, 0.0, 0.1)
        check_number("residual_shield_margin", self.shield_margin, 0.0, 0.1)
        check_number("residual_goal_zone", self.goal_zone, 0.0, 1.0)
        if not isinstance(self.lookahead, bool):
            raise ValueError(f"config field 'residual_lookahead' = {self.lookahead!r}, expected true or false")
        check_number("residual_plans", self.plans, 1, MAX_PLANS, integer=True)
        return self

    @classmethod
    def with_corners(
        cls,
        corners: str,
        scale: float,
        shield_margin: float = 0.0,
        lookahead: bool = False,
        goal_zone: float = 0.0,
        plans: int = 1,
    ) -> "ResidualSpec":
        """Over a named corner rule (policies.planner.CORNER_RULES); with "strict" and a zero
        correction this is the baseline."""
        if corners not in CORNER_RULES:
            raise ValueError(f"residual corners {corners!r}, expected one of {sorted(CORNER_RULES)}")
        tol, speed, check = CORNER_RULES[corners]
        return cls(scale, tol, speed, check, shield_margin, lookahead, goal_zone, plans).validate()

    @property
    def obs_dim(self) -> int:
        """Length of the observation the network sees: the env's plus the planner's hint."""
        return AUG_DIM + 6 * self.lookahead

    def to_meta(self) -> dict[str, Any]:
        """The spec as the policy file's metadata (plain JSON types)."""
        return {"residual_" + k: v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_meta(cls, meta: dict[str, Any]) -> "ResidualSpec":
        """From a policy file's header; files from before a field existed get its old default."""
        return cls(
            **{f.name: meta["residual_" + f.name] for f in dataclasses.fields(cls) if "residual_" + f.name in meta}
        ).validate()


class ResidualComposer:
    """Owns the planner; augments observations and composes base + residual actions."""

    def __init__(self, spec: ResidualSpec, seed: int = 0):
        self.spec = spec.validate()
        self.planner = RRTConnectPolicy(
            seed=seed,
            corner_tol=spec.corner_tol,
            corner_speed=spec.corner_speed,
            corner_check=spec.corner_check,
            plans=spec.plans,
        )
        self.view: RobotView | None = None
        self.base = np.zeros(6)
        self.shielded = 0

    def reset(self, view: RobotView) -> None:
        """New episode: plan with the robot's view (the camera's target and seen branches)."""
        self.view = view
        self.planner.reset(view)
        self.shielded = 0

    def augment(self, obs: np.ndarray) -> np.ndarray:
        """Observation for the network; also fixes this step's base action."""
        self.base = np.asarray(self.planner.act(obs), dtype=float)
        q = self.view.q
        wp = self.planner.waypoint
        wp = self.view.q_cmd if wp is None else wp
        parts = [obs, np.clip(wp - q, -OBS_BOUND, OBS_BOUND), self.base]
        if self.spec.lookahead:
            after = self.planner.waypoint_after
            parts.insert(2, np.clip((wp if after is None else after) - q, -OBS_BOUND, OBS_BOUND))
        return np.concatenate(parts).astype(np.float32)

    def compose(self, residual: np.ndarray) -> np.ndarray:
        """The environment action: base plus the scaled residual, within [-1, 1]; the base alone
        while the planner settles on a corner it may not cut (a correction would keep the arm from
        ever arriving), inside the goal zone, and where the shield refuses the correction."""
        if self.planner.settling or self._near_goal():
            return self.base.copy()
        a = np.clip(self.base + self.spec.scale * np.clip(residual, -1.0, 1.0), -1.0, 1.0)
        if self.spec.shield_margin > 0 and not np.array_equal(a, self.base):
            v = self.view
            q_next = joint_target(v.q_cmd, a, v.step_size)  # the target the environment would set
            if not self.planner.keeps_clear(q_next, self.spec.shield_margin):
                self.shielded += 1
                return self.base.copy()
        return a

    def _near_goal(self) -> bool:
        if self.spec.goal_zone <= 0 or not self.planner.on_last_piece:
            return False
        return bool(np.max(np.abs(self.view.q - self.planner.path[-1])) < self.spec.goal_zone)

    def stats(self) -> dict:
        """The planner's per-episode facts and how many steps the shield dropped the correction."""
        return {**self.planner.stats(), "shielded_steps": self.shielded}
