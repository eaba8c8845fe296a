"""Add-on preferences: default folders, threads, render samples, memory limit for volumes, and
whether Blender's render log reaches the console."""

import os
from contextlib import contextmanager

import bpy

#: The extension's top-level package ("bl_ext.<repo>.scanlab", or "scanlab" in development).
PACKAGE = __package__.rsplit(".", 1)[0]
#: One line when a dependency is missing (then only these preferences are registered).
MISSING = []


class SCANLAB_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = PACKAGE

    capture_root: bpy.props.StringProperty(
        name="Capture folder", subtype="DIR_PATH", default="",
        description="Default parent folder of captures when the panel's folder is empty")
    threads: bpy.props.IntProperty(
        name="Threads", default=0, min=0, max=1024,
        description="Render and numba threads (0 = all cores)")
    default_samples: bpy.props.IntProperty(
        name="Render samples", default=16, min=1, max=4096,
        description="Cycles samples of new rigs unless their settings say otherwise")
    memory_limit_mb: bpy.props.IntProperty(
        name="Memory limit (MB)", default=0, min=0,
        description="Largest cost volume / voxel grid a method may allocate (0 = ScanLab's "
                    "default of 4 GB)")
    show_render_log: bpy.props.BoolProperty(
        name="Show render log", default=False,
        description="Let Blender's render log (\"Fra: ...\", \"Saved: ...\") through to the "
                    "console while ScanLab renders; the environment variable "
                    "SCANLAB_RENDER_LOG=1 or 0 overrides this")

    def draw(self, context):
        col = self.layout.column()
        for line in MISSING:
            col.label(text=line, icon="ERROR")
        if MISSING:
            return
        for name in ("capture_root", "threads", "default_samples", "memory_limit_mb",
                     "show_render_log"):
            col.prop(self, name)


def get(context=None):
    """The preferences, or None when ScanLab is not enabled as an add-on (plain import)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(PACKAGE)
    return addon.preferences if addon is not None else None


@contextmanager
def applied(context=None, scene=None):
    """Apply threads and the memory limit for the duration of a block, then restore them."""
    prefs = get(context)
    if prefs is None:
        yield None
        return
    scene = scene or (context or bpy.context).scene
    saved_env = os.environ.get("SCANLAB_MEMORY_LIMIT_MB")
    saved_threads = (scene.render.threads_mode, scene.render.threads)
    try:
        if prefs.memory_limit_mb > 0:
            os.environ["SCANLAB_MEMORY_LIMIT_MB"] = str(prefs.memory_limit_mb)
        if prefs.threads > 0:
            scene.render.threads_mode, scene.render.threads = "FIXED", prefs.threads
            try:
                import numba
                numba.set_num_threads(min(prefs.threads, numba.config.NUMBA_NUM_THREADS))
            except (ImportError, ValueError):
                pass
        yield prefs
    finally:
        if saved_env is None:
            os.environ.pop("SCANLAB_MEMORY_LIMIT_MB", None)
        else:
            os.environ["SCANLAB_MEMORY_LIMIT_MB"] = saved_env
        scene.render.threads_mode, scene.render.threads = saved_threads


def register():
    bpy.utils.register_class(SCANLAB_AP_preferences)


def unregister():
    bpy.utils.unregister_class(SCANLAB_AP_preferences)
