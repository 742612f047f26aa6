"""Errors of the robot package (it never imports sim; the CLI maps these to exit status 2)."""

from __future__ import annotations


class RobotError(Exception):
    """Base of the robot package's user-facing errors."""
