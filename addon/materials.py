"""Node materials shared by assets, rigs and importers."""

import bpy


def node_material(name):
    """``(material, created)``: the material ``name``, or a new one with an empty node tree.

    Callers build the nodes only when ``created`` is True, so a scene keeps one copy."""
    mat = bpy.data.materials.get(name)
    if mat is not None:
        return mat, False
    mat = bpy.data.materials.new(name)
    if mat.node_tree is None:  # Blender < 5 starts without nodes
        mat.use_nodes = True
    mat.node_tree.nodes.clear()
    return mat, True

