"""Arm kinematics (Pinocchio), IK, Ruckig trajectories and harvest motion primitives."""

from robot.errors import RobotError

__all__ = ["RobotError"]
