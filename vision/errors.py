"""Errors of the vision package (it never imports sim; the CLI maps these to exit status 2)."""

from __future__ import annotations


class VisionError(Exception):
    """Base of the vision package's user-facing errors (bad rig, bad image, bad method)."""
