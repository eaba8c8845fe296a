"""Node materials shared by assets, rigs and importers (the results' colour, normal-map and
texture materials), and the capture-time ``material`` override of the rigs that declare it."""

import bpy

from ..core.errors import InputError
from . import compat


def node_material(name, reuse=True):
    """``(material, created)``: the material ``name``, or a new one with an empty node tree.

    Callers build the nodes only when ``created`` is True, so a scene keeps one copy.
    ``reuse=False`` always makes a new one (Blender suffixes the name if it is taken), for
    materials that show one result's images."""
    mat = bpy.data.materials.get(name) if reuse else None
    if mat is not None:
        return mat, False
    mat = bpy.data.materials.new(name)
    compat.node_tree(mat).nodes.clear()
    return mat, True


def shader_material(name, shader, roughness=None, reuse=True):
    """``(material, shader_node, created)``: :func:`node_material` with a new ``shader`` node
    (a node type such as ``ShaderNodeBsdfDiffuse``) on the output's Surface, its Roughness set
    when given; ``shader_node`` is None when an existing material is returned as it is."""
    mat, created = node_material(name, reuse)
    if not created:
        return mat, None, False
    nt = mat.node_tree
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    node = nt.nodes.new(shader)
    if roughness is not None:
        node.inputs["Roughness"].default_value = roughness
    nt.links.new(node.outputs["BSDF"], out.inputs["Surface"])
    return mat, node, True


# --- the materials of imported results ---------------------------------------------------
#: Point attribute holding a result's colours (read by :func:`color_material`).
COLOR_ATTRIBUTE = "Col"
#: UV map of imported meshes: pixel centres of the reference camera's image for normal maps,
#: the ``s``, ``t`` attributes for textured meshes.
UV_MAP = "UVMap"
_MATERIAL = "ScanLab Result Color"


def color_material(name=_MATERIAL):
    """A material whose base colour is the ``Col`` attribute (geometry or instancer)."""
    mat, bsdf, created = shader_material(name, "ShaderNodeBsdfPrincipled", roughness=1.0)
    if not created:
        return mat
    nt = mat.node_tree
    attr = nt.nodes.new("ShaderNodeAttribute")
    attr.attribute_type = "GEOMETRY"
    attr.attribute_name = COLOR_ATTRIBUTE
    nt.links.new(attr.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def normal_map_material(name, normal_image, albedo_image=None, space="OBJECT", uv_map=None):
    """A material: UV > Image Texture (normals, Non-Color) > Normal Map (``space``) > Diffuse
    BSDF, whose colour is the albedo image (UV) or 0.8 grey.

    ``space`` is ``OBJECT`` for the world-normal image on the relief mesh (its vertices are in
    world coordinates, so object space is world space until it is moved, and moving it carries
    the normals along), ``TANGENT`` for the tangent-space image on a plane or UV-mapped mesh.
    The Diffuse BSDF makes a photometric-stereo result render as the dome saw the object.
    ``uv_map`` names the UV map the images and tangents follow (default :data:`UV_MAP`).
    """
    uv_map = uv_map or UV_MAP
    mat, bsdf, _ = shader_material(name, "ShaderNodeBsdfDiffuse", roughness=0.0, reuse=False)
    nt = mat.node_tree
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = uv_map
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = normal_image
    tex.extension = "EXTEND"
    nmap = nt.nodes.new("ShaderNodeNormalMap")
    nmap.space = space
    nmap.uv_map = uv_map
    nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], nmap.inputs["Color"])
    nt.links.new(nmap.outputs["Normal"], bsdf.inputs["Normal"])
    if albedo_image is not None:
        alb = nt.nodes.new("ShaderNodeTexImage")
        alb.image = albedo_image
        alb.extension = "EXTEND"
        nt.links.new(uv.outputs["UV"], alb.inputs["Vector"])
        nt.links.new(alb.outputs["Color"], bsdf.inputs["Color"])
    else:
        bsdf.inputs["Color"].default_value = (0.8, 0.8, 0.8, 1.0)
    return mat


def texture_material(name, image):
    """A material: UV map > Image Texture (linear colour) > Principled BSDF base colour."""
    mat, bsdf, _ = shader_material(name, "ShaderNodeBsdfPrincipled", roughness=1.0, reuse=False)
    nt = mat.node_tree
    uv = nt.nodes.new("ShaderNodeUVMap")
    uv.uv_map = UV_MAP  # the map _mesh_object makes from the s, t attributes
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = image
    nt.links.new(uv.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


# --- the ``material`` override of a capture ---------------------------------------------------
#: What each ``material`` choice of a rig (core/rigs.py MATERIAL) renders with. Every one is
#: reciprocal (Helmholtz pairs rely on that) and uniform in colour.
OVERRIDES = {
    "diffuse": "Diffuse BSDF, albedo 0.7, roughness 0 (Lambertian: what photometric stereo "
               "assumes)",
    "glossy": "Diffuse BSDF (albedo 0.5) + GGX Glossy BSDF (0.5, roughness 0.2): a plastic with "
              "a specular lobe",
    "velvet": "Diffuse BSDF (albedo 0.2) + microfiber Sheen BSDF (0.8, roughness 0.5): bright "
              "toward grazing angles",
    "metal": "Metallic BSDF (GGX, roughness 0.3, physical conductor, gold-coloured)",
}


def override_material(kind):
    """The shared material of the override ``kind`` (one of :data:`OVERRIDES`), built once.

    Returns
    -------
    bpy.types.Material
        Named ``ScanLab Override <kind>``.
    """
    if kind not in OVERRIDES:
        raise InputError(f"unknown material override {kind!r}; choices are asis, "
                         f"{', '.join(OVERRIDES)}")
    mat, created = node_material(f"ScanLab Override {kind}")
    if not created:
        return mat
    nt = mat.node_tree
    out = nt.nodes.new("ShaderNodeOutputMaterial")

    def diffuse(albedo):
        node = nt.nodes.new("ShaderNodeBsdfDiffuse")
        node.inputs["Color"].default_value = (albedo, albedo, albedo, 1.0)
        node.inputs["Roughness"].default_value = 0.0
        return node

    def add(a, b):
        node = nt.nodes.new("ShaderNodeAddShader")
        nt.links.new(a.outputs[0], node.inputs[0])
        nt.links.new(b.outputs[0], node.inputs[1])
        return node

    if kind == "diffuse":
        surface = diffuse(0.7)
    elif kind == "glossy":
        gloss = nt.nodes.new("ShaderNodeBsdfGlossy")
        gloss.distribution = "GGX"  # multiscatter GGX is not exactly reciprocal
        gloss.inputs["Color"].default_value = (0.5, 0.5, 0.5, 1.0)
        gloss.inputs["Roughness"].default_value = 0.2
        surface = add(diffuse(0.5), gloss)
    elif kind == "velvet":
        sheen = nt.nodes.new("ShaderNodeBsdfSheen")
        sheen.distribution = "MICROFIBER"
        sheen.inputs["Color"].default_value = (0.8, 0.8, 0.8, 1.0)
        sheen.inputs["Roughness"].default_value = 0.5
        surface = add(diffuse(0.2), sheen)
    else:
        surface = nt.nodes.new("ShaderNodeBsdfMetallic")
        surface.distribution = "GGX"
        surface.fresnel_type = "PHYSICAL_CONDUCTOR"
        surface.inputs["Roughness"].default_value = 0.3
        # gold (complex IOR at R, G, B), for a coloured metal
        surface.inputs["IOR"].default_value = (0.18, 0.42, 1.37)
        surface.inputs["Extinction"].default_value = (3.42, 2.35, 1.77)
    nt.links.new(surface.outputs[0], out.inputs["Surface"])
    return mat


def apply_material_override(objects, kind, state):
    """Render ``objects`` with the override material ``kind`` until ``state`` is restored.

    Every material slot of each object is switched to an object-level link holding the
    override, so the mesh data (possibly shared with other objects) and its materials are left
    as they are; an object without slots gets one for the capture, removed on restore.

    Parameters
    ----------
    objects : iterable of bpy.types.Object
    kind : str
        ``asis`` (nothing changes) or one of :data:`OVERRIDES`.
    state : scanlab.addon.capture.SceneState
        Records every change; its ``restore()`` puts the user's materials back.
    """
    if kind == "asis":
        return
    mat = override_material(kind)
    for obj in objects:
        if obj is None or not hasattr(obj.data, "materials"):
            continue
        if len(obj.material_slots) == 0:
            obj.data.materials.append(None)
            # clear(), not pop(): pop leaves the object's slot count at 1 (bpy 5.0.1)
            state.call_on_restore(obj.data.materials.clear)
        for slot in obj.material_slots:
            state.set(slot, "link", "OBJECT")
            state.set(slot, "material", mat)
