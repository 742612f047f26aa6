"""The localisation's answer for one bloom or fruit (shared by the pipeline and the fusion)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from vision.camera import FloatArray
from vision.errors import VisionError


@dataclass(frozen=True)
class Target:
    """One localised bloom (rose) or fruit (litchi).

    Attributes:
        position: (3,) position in the world frame [m].
        cameras: Indices (rig order) of the cameras that matched it.
        pixels: (n, 2) its pixel in each of those cameras [px].
        reprojection_error_px: RMS reprojection error over those cameras [px].
    """

    position: FloatArray
    cameras: tuple[int, ...]
    pixels: FloatArray
    reprojection_error_px: float

    def __post_init__(self) -> None:
        pos = np.asarray(self.position, dtype=np.float64).reshape(3)
        pix = np.asarray(self.pixels, dtype=np.float64).reshape(-1, 2)
        if pix.shape[0] != len(self.cameras):
            raise VisionError(f"target: {pix.shape[0]} pixel(s) for {len(self.cameras)} camera(s)")
        pos.flags.writeable = False
        pix.flags.writeable = False
        object.__setattr__(self, "position", pos)
        object.__setattr__(self, "pixels", pix)
        object.__setattr__(self, "cameras", tuple(int(c) for c in self.cameras))

    def to_dict(self) -> dict[str, Any]:
        """The localisation-answer record (DESIGN.md)."""
        return {
            "position": [round(float(x), 6) for x in self.position],
            "cameras": list(self.cameras),
            "pixels": [[round(float(u), 3), round(float(v), 3)] for u, v in self.pixels],
            "reprojection_error_px": round(float(self.reprojection_error_px), 4),
        }
