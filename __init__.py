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


#: What the extension imports besides Blender's own numpy: (module, distribution).
DEPENDENCIES = (("numba", "numba"), ("cv2", "opencv-python-headless"),
                ("skimage", "scikit-image"), ("xatlas", "xatlas"), ("scipy", "scipy"))
_REGISTERED = []  # "full", or "preferences" when dependencies were missing


def missing_dependencies():
    """Distributions of :data:`DEPENDENCIES` this Python cannot import (found, not imported)."""
    import importlib.util
    return [dist for module, dist in DEPENDENCIES if importlib.util.find_spec(module) is None]


def _self_contained_zip_name():
    """The zip that carries the dependencies for this machine (scanlab-<version>-linux_x64.zip)."""
    import os
    import platform
    import sys
    version = "<version>"
    try:
        import tomllib
        with open(os.path.join(os.path.dirname(__file__), "blender_manifest.toml"), "rb") as f:
            version = tomllib.load(f)["version"]
    except (OSError, KeyError, ValueError, ImportError):
        pass
    system = {"win32": "windows", "darwin": "macos"}.get(sys.platform, sys.platform)
    machine = platform.machine().lower()
    arch = {"x86_64": "x64", "amd64": "x64", "aarch64": "arm64"}.get(machine, machine)
    return f"scanlab-{version}-{system}_{arch}.zip"  # as blender_ext.py --split-platforms names it


def register():
    """Blender entry point: register properties, operators and panels.

    When Blender's Python lacks a dependency (the plain zip in a stock Blender), only the
    preferences are registered, showing one line that names what is missing and the zip to use;
    the same line goes to stderr. No traceback, nothing half registered."""
    import sys
    from .addon import preferences
    missing = missing_dependencies()
    if missing:
        message = (f"ScanLab: {', '.join(missing)} {'is' if len(missing) == 1 else 'are'} "
                   f"not in Blender's Python; install the self-contained "
                   f"{_self_contained_zip_name()} (make extension-wheels) instead of this zip")
        print(message, file=sys.stderr)
        preferences.MISSING[:] = [message]
        preferences.register()
        _REGISTERED.append("preferences")
        return
    _numba_cache_in_user_folder()
    from . import addon
    addon.register()
    _REGISTERED.append("full")


def unregister():
    """Blender entry point: undo exactly what :func:`register` did."""
    import os
    from .addon import preferences
    if _REGISTERED and _REGISTERED.pop() == "preferences":
        preferences.unregister()
        preferences.MISSING.clear()
        return
    from . import addon
    addon.unregister()
    while _ENV_SET:
        os.environ.pop(_ENV_SET.pop(), None)
