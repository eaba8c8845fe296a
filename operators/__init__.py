"""Operator classes (thin: parse properties, call addon/ and core/, report)."""

import bpy

from . import capture, common, merge, reconstruct, results, rig

_classes = []


def register():
    _classes[:] = [*rig.CLASSES, *capture.CLASSES, reconstruct.make_operator(), *results.CLASSES,
                  *merge.CLASSES]
    for cls in _classes:
        bpy.utils.register_class(cls)


def unregister():
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)
    _classes.clear()
    common.release_long_job()
