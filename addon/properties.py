"""Scene properties (``scene.scanlab``): what the panel edits between operator calls.

Method parameters are generated from ``core.registry`` at register time: one property per
(method, parameter) in ``scene.scanlab.params``, named ``<method>__<param>``, with the
registry's default, range and help text.
"""

import bpy

from ..core import registry

# Blender keeps only a pointer to enum items returned by callbacks: keep them alive here.
_ENUM_CACHE = {}


def param_property(p, name=None):
    """A ``bpy.props`` property for a :class:`~scanlab.core.registry.Param`."""
    opts = {"name": name or p.name.replace("_", " "), "description": p.help}
    if p.type is bool:
        return bpy.props.BoolProperty(default=bool(p.default), **opts)
    if p.type is int:
        rng = {k: int(v) for k, v in (("min", p.min), ("max", p.max)) if v is not None}
        return bpy.props.IntProperty(default=int(p.default), **rng, **opts)
    if p.type is float:
        rng = {k: float(v) for k, v in (("min", p.min), ("max", p.max)) if v is not None}
        return bpy.props.FloatProperty(default=float(p.default), **rng, **opts)
    if p.choices:
        items = [(c, c, "") for c in p.choices]
        _ENUM_CACHE[("param", id(p))] = items
        return bpy.props.EnumProperty(items=items, default=str(p.default), **opts)
    return bpy.props.StringProperty(default=str(p.default), **opts)


def method_items(_self=None, _context=None):
    items = [(m.name, m.label or m.name, m.summary) for m in registry.methods()]
    _ENUM_CACHE["methods"] = items or [("NONE", "(no methods)", "no method is registered")]
    return _ENUM_CACHE["methods"]


def rig_items(_self=None, _context=None):
    from . import rigs
    items = [(k, k.replace("_", " ").title(), registry.rig(k)["summary"]) for k in rigs.kinds()]
    _ENUM_CACHE["rigs"] = items or [("NONE", "(no rigs)", "no rig can be built")]
    return _ENUM_CACHE["rigs"]


def make_params_group():
    """A PropertyGroup class with one property per (method, parameter) of the registry."""
    ann = {}
    for m in registry.methods():
        for p in m.params:
            ann[f"{m.name}__{p.name}"] = param_property(p)
    return type("SCANLAB_PG_method_params", (bpy.types.PropertyGroup,), {"__annotations__": ann})


class SCANLAB_PG_result(bpy.types.PropertyGroup):
    """One imported result as the Results list shows it."""

    object_name: bpy.props.StringProperty(name="Object")
    method: bpy.props.StringProperty(name="Method")
    folder: bpy.props.StringProperty(name="Folder", subtype="DIR_PATH")
    summary: bpy.props.StringProperty(name="Metrics")


def make_settings_group(params_cls):
    class SCANLAB_PG_settings(bpy.types.PropertyGroup):
        """ScanLab settings of a scene."""

        rig_kind: bpy.props.EnumProperty(name="Rig", items=rig_items,
                                         description="Kind of capture rig to add")
        capture_dir: bpy.props.StringProperty(
            name="Capture folder", subtype="DIR_PATH", default="//scanlab/capture",
            description="Folder the capture is written to (// = next to the .blend file)")
        overwrite: bpy.props.BoolProperty(
            name="Overwrite", default=False,
            description="Replace an existing capture folder")
        method: bpy.props.EnumProperty(name="Method", items=method_items,
                                       description="Reconstruction method")
        result_dir: bpy.props.StringProperty(
            name="Result folder", subtype="DIR_PATH", default="//scanlab/result",
            description="Folder the reconstruction results are saved to, one sub-folder "
                        "per method ('' = do not save)")
        overwrite_result: bpy.props.BoolProperty(
            name="Overwrite", default=False,
            description="Replace the method's earlier result folder; off, a new result goes "
                        "to <method>_2, _3 ... and the earlier one stays")
        import_as: bpy.props.EnumProperty(
            name="Import as", default="SURFACE",
            items=(("SURFACE", "Surface", "depth maps as a mesh that does not bridge depth jumps"),
                   ("POINTS", "Points", "depth maps as a coloured point cloud")),
            description="How an image-based result (depth map) is imported")
        fuse: bpy.props.EnumProperty(
            name="Fuse", default="NONE",
            items=(("NONE", "None", "import the method's own result"),
                   ("TSDF", "TSDF", "a watertight mesh by volumetric (signed-distance) fusion"),
                   ("POISSON", "Poisson", "a watertight mesh by screened Poisson "
                                          "reconstruction")),
            description="Turn the result into one watertight mesh")
        texture: bpy.props.BoolProperty(
            name="Texture", default=False,
            description="UV-unwrap the mesh (xatlas) and bake a texture from the captured "
                        "images")
        params: bpy.props.PointerProperty(type=params_cls)
        results: bpy.props.CollectionProperty(type=SCANLAB_PG_result)
        results_index: bpy.props.IntProperty(default=0)
        progress: bpy.props.FloatProperty(name="Progress", min=0.0, max=1.0, subtype="FACTOR")
        status: bpy.props.StringProperty(name="Status")

    return SCANLAB_PG_settings


_classes = []


def register():
    params_cls = make_params_group()
    settings_cls = make_settings_group(params_cls)
    _classes[:] = [params_cls, SCANLAB_PG_result, settings_cls]
    for cls in _classes:
        bpy.utils.register_class(cls)
    bpy.types.Scene.scanlab = bpy.props.PointerProperty(type=settings_cls)


def unregister():
    del bpy.types.Scene.scanlab
    for cls in reversed(_classes):
        bpy.utils.unregister_class(cls)
    _classes.clear()
    _ENUM_CACHE.clear()


def method_overrides(scene, method):
    """The panel's values of ``method``'s parameters (name -> value)."""
    group = scene.scanlab.params
    out = {}
    for p in method.params:
        key = f"{method.name}__{p.name}"
        if hasattr(group, key):
            out[p.name] = getattr(group, key)
    return out
