"""`harvest localize`, `harvest segment`, `harvest calibrate` (filled in by the vision issue)."""

from __future__ import annotations

import argparse
from typing import Any


def register(subparsers: Any) -> None:
    """Register the vision subcommands."""
    del subparsers  # the vision issue adds localize / segment / calibrate here


def _unused(args: argparse.Namespace) -> int:  # pragma: no cover
    return 0
