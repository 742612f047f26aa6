"""Camera rigs, calibration, segmentation, matching, triangulation and localisation pipelines.

Knows nothing of MuJoCo: it takes images and a camera rig.
"""

from vision.camera import Camera, Rig, look_at
from vision.errors import VisionError

__all__ = ["Camera", "Rig", "VisionError", "look_at"]
