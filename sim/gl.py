"""Headless OpenGL set-up: EGL by default, one clear error when it is missing.

MUJOCO_GL must be set before mujoco is first imported, so `sim/__init__.py` calls
`configure_backend()` first thing.
"""

from __future__ import annotations

import os

_DEBIAN_PACKAGES = "libegl1 libgl1-mesa-dri"


def configure_backend() -> str:
    """Default MUJOCO_GL (and PYOPENGL_PLATFORM) to EGL unless the user chose a backend."""
    backend = os.environ.setdefault("MUJOCO_GL", "egl")
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


def missing_gl_message(exc: BaseException) -> str:
    """The one line a user sees when off-screen rendering cannot start."""
    backend = os.environ.get("MUJOCO_GL", "egl")
    return (
        f"off-screen rendering ({backend}) is unavailable: {exc}. "
        f"Install the Debian packages {_DEBIAN_PACKAGES} (apt-get install {_DEBIAN_PACKAGES}), "
        "or set MUJOCO_GL=osmesa with libosmesa6 installed."
    )
