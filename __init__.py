"""ScanLab: a 3D-photography lab for Blender.

This folder is at once the Blender extension (``bl_ext.<repo>.scanlab``) and the Python package
``scanlab``. Importing it never imports ``bpy``: Blender-side code is loaded by ``register()``,
or on demand by ``scanlab.scan`` / ``scanlab.capture``.
"""

__all__ = ["stereo", "scan", "capture", "reconstruct", "register", "unregister"]


def stereo(left, right, method="ssd", max_disparity=64, min_disparity=0, **params):
    """Disparity of a rectified pair; see :func:`scanlab.jobs.api.stereo`."""
    from .jobs.api import stereo as _stereo
    return _stereo(left, right, method=method, max_disparity=max_disparity,
                   min_disparity=min_disparity, **params)


def scan(obj, rig="stereo", method="ssd", out=None, **kwargs):
    """Capture ``obj`` with ``rig`` and reconstruct it; see :func:`scanlab.jobs.api.scan`."""
    from .jobs.api import scan as _scan
    return _scan(obj, rig=rig, method=method, out=out, **kwargs)


def capture(obj, rig="stereo", out=None, **kwargs):
    """Render a capture folder of ``obj``; see :func:`scanlab.jobs.api.capture`."""
    from .jobs.api import capture as _capture
    return _capture(obj, rig=rig, out=out, **kwargs)


def reconstruct(capture_dir, method="ssd", out=None, **kwargs):
    """Reconstruct a capture folder; see :func:`scanlab.jobs.api.reconstruct`."""
    from .jobs.api import reconstruct as _reconstruct
    return _reconstruct(capture_dir, method=method, out=out, **kwargs)


_ENV_SET = []


def _numba_cache_in_user_folder():
    """Point numba's cache at the extension's user folder (never inside the installed
    extension), unless the environment already chose one."""
    import os
    if os.environ.get("NUMBA_CACHE_DIR"):
        return
    try:
        import bpy
        path = bpy.utils.extension_path_user(__package__, path="numba", create=True)
    except Exception:  # noqa: BLE001 - not loaded as an extension (plain "import scanlab")
        return
    os.environ["NUMBA_CACHE_DIR"] = path
    _ENV_SET.append("NUMBA_CACHE_DIR")


def register():
    """Blender entry point: register properties, operators and panels."""
    _numba_cache_in_user_folder()
    from . import addon
    addon.register()


def unregister():
    """Blender entry point: undo exactly what :func:`register` did."""
    import os
    from . import addon
    addon.unregister()
    while _ENV_SET:
        os.environ.pop(_ENV_SET.pop(), None)
