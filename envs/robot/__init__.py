"""The paper's arm: constants, MJCF model, kinematics, dynamics, workspace, motion law."""

from envs.robot.model import load_model

__all__ = ["load_model"]
