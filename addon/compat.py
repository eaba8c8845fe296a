"""What differs between the Blender versions ScanLab supports (4.5 LTS, 5.2 LTS, 5.3).

Every difference is decided by what the running Blender has (an attribute, a file's own names,
a folder that exists), not by its version number, so a version in between or after behaves as
the nearest one it resembles. Measured with the PyPI ``bpy`` wheels 4.5.18, 5.0.1, 5.1.2, 5.2.4
and 5.3.1; see BLENDER-NOTES (Versions) and ``tests/compat/``.

- Image format: ``ImageFormatSettings.media_type`` exists from 5.0 on; 4.5 has only
  ``file_format`` (``OPEN_EXR`` / ``OPEN_EXR_MULTILAYER``).
- Multilayer EXR: 5.x writes one EXR part per pass ("ViewLayer.Depth", channels
  "ViewLayer.Depth.Z"), 4.5 one part with every channel, and the object-index pass is
  "ViewLayer.IndexOB.X" in 4.5 ("ViewLayer.Object Index.X" in 5.x).
  :func:`exr_passes` groups channels by the names the file has.
- OpenImageIO: inside Blender's own Python, under ``python/lib/pythonX.Y/site-packages``
  (``python/lib/site-packages`` on Windows), which is not on ``sys.path``.
- Node trees: 4.5 creates materials, worlds and lights without nodes (``node_tree`` None until
  ``use_nodes = True``); 5.x always gives them one and deprecates ``use_nodes`` (a
  DeprecationWarning on every use, "expected to be removed in Blender 6.0").
"""

import glob
import os
import sys
import warnings

import bpy

from ..core.errors import ScanLabError

#: Pass names as ScanLab uses them -> other names Blender versions write for the same pass.
PASS_ALIASES = {"Object Index": ("IndexOB",)}
_CANONICAL = {alias: name for name, aliases in PASS_ALIASES.items() for alias in aliases}
#: Channel order within a pass (an EXR stores channels sorted by name: A, B, G, R).
_CHANNEL_ORDER = {c: i for i, c in enumerate("RGBAXYZUVW")}


# --- image format ------------------------------------------------------------------------------
def use_exr(state, image_settings, multilayer=False):
    """Make ``image_settings`` write 32-bit float EXR (ZIP): one RGB image, or every pass.

    Parameters
    ----------
    state : scanlab.addon.capture.SceneState
        The user's format is put back on restore, media type before file format before colour
        depth: 5.x refuses a file format of the other media type ("JPEG" while the media type
        is multilayer) and resets the depth with the format.
    image_settings : bpy.types.ImageFormatSettings
    multilayer : bool
    """
    im = image_settings
    has_media = hasattr(im, "media_type")  # Blender >= 5.0
    names = (("media_type",) if has_media else ()) + (
        "file_format", "color_mode", "color_depth", "exr_codec")
    saved = [(name, getattr(im, name)) for name in names]

    def restore():
        errors = []
        for name, value in saved:
            try:
                setattr(im, name, value)
            except (TypeError, ValueError) as err:  # a value the restored format lacks
                errors.append(f"{name}: {err}")
        if errors:
            raise RuntimeError("; ".join(errors))

    state.call_on_restore(restore, key=(im.as_pointer(), "image format"))
    if has_media:
        im.media_type = "MULTI_LAYER_IMAGE" if multilayer else "IMAGE"
    im.file_format = "OPEN_EXR_MULTILAYER" if multilayer else "OPEN_EXR"
    im.color_mode = "RGBA" if multilayer else "RGB"  # multilayer: alpha marks the background
    im.color_depth = "32"
    im.exr_codec = "ZIP"


def image_format(image_settings):
    """``(media_type or None, file_format)``: what the settings write, on any version."""
    return getattr(image_settings, "media_type", None), image_settings.file_format


# --- node trees ---------------------------------------------------------------------------------
def node_tree(idblock):
    """The node tree of a material, world or light, switched on where it is not (4.5).

    Parameters
    ----------
    idblock : bpy.types.Material, bpy.types.World or bpy.types.Light

    Returns
    -------
    bpy.types.NodeTree
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # 5.x: always on, and deprecated
        if hasattr(idblock, "use_nodes") and not idblock.use_nodes:
            idblock.use_nodes = True
    return idblock.node_tree


# --- multilayer EXR pass names -----------------------------------------------------------------
def pass_name(name):
    """ScanLab's name for a pass as a Blender version wrote it ("IndexOB" -> "Object Index")."""
    return _CANONICAL.get(name, name)


def exr_passes(parts):
    """Group the channels of an EXR's parts into passes by the names the file carries.

    Parameters
    ----------
    parts : list of (part_name, channel_names, (H, W, C) array)
        As read from the file, one entry per EXR part (sub-image).

    Returns
    -------
    dict of str -> (H, W, C) float32
        ScanLab's pass names ("Combined", "Depth", "Normal", "Object Index", "Position", ...);
        channels in R, G, B, A or X, Y, Z order. A single-layer EXR (channels "R", "G", "B")
        is one pass named after its part, or "Combined".
    """
    import numpy as np
    grouped = {}  # pass -> [(order, index, part index, channel index)]
    for p, (part_name, channels, _) in enumerate(parts):
        for c, full in enumerate(channels):
            if "." in full:
                head, chan = full.rsplit(".", 1)
                name = head.rsplit(".", 1)[-1]  # drop the view layer ("ViewLayer.Depth")
            else:  # "R": the pass is the part (5.x single-layer) or the whole image
                chan = full
                name = (part_name or "Combined").rsplit(".", 1)[-1]
            grouped.setdefault(pass_name(name), []).append(
                (_CHANNEL_ORDER.get(chan, len(_CHANNEL_ORDER)), c, p))
    out = {}
    for name, chans in grouped.items():
        chans.sort()
        out[name] = np.stack([parts[p][2][:, :, c] for _, c, p in chans], axis=2).astype(
            np.float32, copy=False)
    return out


# --- OpenImageIO -------------------------------------------------------------------------------
def python_site_packages():
    """The site-packages folders of Blender's own Python (existing ones only)."""
    root = bpy.utils.system_resource("PYTHON")
    here = f"python{sys.version_info[0]}.{sys.version_info[1]}"
    found = []
    for pattern in (os.path.join(root, "lib", here, "site-packages"),
                    os.path.join(root, "lib", "site-packages"),   # Windows
                    os.path.join(root, "lib", "python3*", "site-packages")):
        for path in sorted(glob.glob(pattern)):
            if os.path.isdir(path) and path not in found:
                found.append(path)
    return found


def openimageio():
    """The OpenImageIO module that ships inside Blender (added to ``sys.path`` if needed).

    Raises
    ------
    ScanLabError
        When this Blender has none (the 4.2 ``bpy`` wheel, for one).
    """
    try:
        import OpenImageIO
        return OpenImageIO
    except ImportError:
        pass
    for site in python_site_packages():
        if os.path.isdir(os.path.join(site, "OpenImageIO")) or \
                glob.glob(os.path.join(site, "OpenImageIO*")):
            if site not in sys.path:
                sys.path.append(site)
            import OpenImageIO
            return OpenImageIO
    raise ScanLabError(
        f"Blender {bpy.app.version_string} has no OpenImageIO module (looked in "
        f"{', '.join(python_site_packages()) or bpy.utils.system_resource('PYTHON')}); "
        "ScanLab reads its renders with it and needs Blender 4.5 or later")
