"""Arm kinematics (Pinocchio), IK, Ruckig trajectories and harvest motion primitives.

Everything is in the frame of the arm's own MJCF (assets/arm/arm.xml); the package never
imports MuJoCo, sim or vision.
"""

from robot.arm import Arm, Clipper, JointLimits, ServoGains, approach_pitch, servo_ctrl
from robot.errors import RobotError
from robot.harvest import (
    REGRIP_SEGMENTS,
    SEGMENTS,
    CartesianLimits,
    HarvestConfig,
    HarvestPlan,
    PlanningError,
    Segment,
    approach_direction,
    cartesian_line,
    order_targets,
    path_length,
    plan_carry,
    plan_harvest,
    plan_regrip,
)
from robot.ik import IKResult, solve_ik
from robot.trajectory import (
    CONTROL_DT,
    JointTrajectory,
    concatenate,
    hold,
    plan_trajectory,
    plan_waypoints,
    ruckig_trajectory,
    sample,
    trajectory_duration,
)

__all__ = [
    "CONTROL_DT",
    "REGRIP_SEGMENTS",
    "SEGMENTS",
    "Arm",
    "CartesianLimits",
    "Clipper",
    "HarvestConfig",
    "HarvestPlan",
    "IKResult",
    "JointLimits",
    "JointTrajectory",
    "PlanningError",
    "RobotError",
    "Segment",
    "ServoGains",
    "approach_direction",
    "approach_pitch",
    "cartesian_line",
    "concatenate",
    "hold",
    "order_targets",
    "path_length",
    "plan_carry",
    "plan_harvest",
    "plan_regrip",
    "plan_trajectory",
    "plan_waypoints",
    "ruckig_trajectory",
    "sample",
    "servo_ctrl",
    "solve_ik",
    "trajectory_duration",
]
