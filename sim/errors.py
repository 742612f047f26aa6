"""The simulator's exceptions: one base, subclasses whose messages name what is wrong."""

from __future__ import annotations


class HarvestError(Exception):
    """Base of every error the simulator reports to a user (exit status 2 from the CLI)."""


class ScenarioError(HarvestError):
    """A scenario file or override is malformed; the message names the offending key."""


class RenderingUnavailableError(HarvestError):
    """Off-screen OpenGL (EGL/Mesa) could not be initialised."""


class SceneError(HarvestError):
    """A scene could not be built from the scenario (e.g. assets missing)."""
