"""Subcommands of the `harvest` CLI, one module each (see `sim.cli.COMMAND_MODULES`)."""
