"""The `harvest` command: one entry point, subcommands, `main() -> int`.

Each subcommand lives in a module of `sim.commands` that defines `register(subparsers)`; the
modules keep heavy imports (mujoco, cv2) inside their `run` functions so `harvest --help` is fast.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from robot.errors import RobotError
from sim.errors import HarvestError
from vision.errors import VisionError

# One explicit list of subcommand modules (no import-time registry magic).
COMMAND_MODULES: tuple[str, ...] = (
    "sim.commands.scene",
    "sim.commands.run",
    "sim.commands.vision",
    "sim.commands.campaign",
    "sim.commands.experiment",
)

USER_ERRORS = (HarvestError, VisionError, RobotError)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every subcommand registered."""
    parser = argparse.ArgumentParser(
        prog="harvest",
        description="Headless MuJoCo simulator of a robotic rose and litchi harvester.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one subcommand; user errors print one line and return exit status 2."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args))
    except USER_ERRORS as exc:
        print(f"harvest {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"harvest {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
