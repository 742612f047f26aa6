"""The harvest simulator: scenarios, procedural plants, scenes, rendering, episodes, CLI."""

from sim.gl import configure_backend

configure_backend()
