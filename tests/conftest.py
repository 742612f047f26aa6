"""Test set-up: the headless GL backend is chosen before any test module imports MuJoCo."""

import sim.gl

sim.gl.configure_backend()
