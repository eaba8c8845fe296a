"""Several views of one rig: the rig turned about the vertical axis through its target.

``scan --fuse`` captures a one-sided rig (stereo, structured light, a laser sweep, a
time-of-flight camera ...) from several positions around the object and fuses the results.
The rig's root Empty is turned, so its cameras, lights and projector move together and every
capture stays in world coordinates: the views need no alignment to be fused.
"""

import math

import bpy
import numpy as np
from mathutils import Matrix, Vector

from .rigs import rig_target


def target_center(target):
    """World centre (Vector) of the object's bounding box."""
    corners = [target.matrix_world @ Vector(c) for c in target.bound_box]
    lo = np.min(np.array(corners), axis=0)
    hi = np.max(np.array(corners), axis=0)
    return Vector((0.5 * (lo + hi)).tolist())


def turn_rig(root, angle_deg, base=None):
    """Put the rig at ``angle_deg`` about the vertical (world Z) axis through its target's
    centre, from its pose ``base`` (the root's world matrix to turn; default the current one).

    Returns
    -------
    mathutils.Matrix
        ``base``, so the caller can put the rig back with ``turn_rig(root, 0, base)``.
    """
    base = root.matrix_world.copy() if base is None else base
    c = target_center(rig_target(root))
    turn = Matrix.Translation(c) @ Matrix.Rotation(math.radians(angle_deg), 4, "Z") @ \
        Matrix.Translation(-c)
    root.matrix_world = turn @ base
    bpy.context.view_layer.update()  # children's matrix_world is stale until then
    return base
