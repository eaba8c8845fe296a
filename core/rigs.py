"""Rig kinds and their settings, declared without bpy so the CLI and panel can list them.

The Blender side (``addon/rigs/<kind>.py``) builds each rig from these settings.
"""

from .registry import Param, register_rig

#: Settings every rig accepts.
COMMON = (
    Param("resolution_x", int, 160, "image width in pixels", min=16, max=8192),
    Param("resolution_y", int, 120, "image height in pixels", min=16, max=8192),
    Param("samples", int, 16, "Cycles samples per pixel for the images", min=1, max=4096),
    Param("focal_mm", float, 50.0, "lens focal length (mm, 36 mm sensor width)", min=1.0, max=2000.0),
    Param("margin", float, 1.15, "framing margin around the object (1 = tight)", min=1.0, max=10.0),
)

register_rig("stereo", "two parallel cameras (optional toe-in) looking at the object", COMMON + (
    Param("baseline", float, 0.0, "distance between the cameras (metres); 0 = 1/8 of the "
          "camera distance", min=0.0, max=100.0),
    Param("toe_in_deg", float, 0.0, "each camera turned inward by this angle (degrees); "
          "non-zero makes a converging pair that is rectified before matching", min=0.0, max=45.0),
))
