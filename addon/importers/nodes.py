"""Geometry Nodes groups that show (and render) vertex meshes as points, discs or cubes."""

import bpy

from ..materials import color_material
from .objects import NORMAL_ATTRIBUTE


def _io_group(name):
    ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
    ng.interface.new_socket(name="Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    ng.interface.new_socket(name="Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    gin = ng.nodes.new("NodeGroupInput")
    gout = ng.nodes.new("NodeGroupOutput")
    return ng, gin, gout


def points_node_group(radius):
    """Geometry Nodes: vertices -> points of ``radius`` with the colour material."""
    ng, gin, gout = _io_group("ScanLab Points")
    to_points = ng.nodes.new("GeometryNodeMeshToPoints")
    to_points.inputs["Radius"].default_value = radius
    setmat = ng.nodes.new("GeometryNodeSetMaterial")
    setmat.inputs["Material"].default_value = color_material()
    ng.links.new(gin.outputs[0], to_points.inputs["Mesh"])
    ng.links.new(to_points.outputs["Points"], setmat.inputs["Geometry"])
    ng.links.new(setmat.outputs["Geometry"], gout.inputs[0])
    return ng


def _instancing_group(name, instance, rotation=None):
    """Geometry Nodes: each vertex -> a copy of ``instance`` (a node with a ``Mesh`` output),
    turned by ``rotation`` (a node with a ``Rotation`` output) when given; realized, so the
    vertex colour ``Col`` carries over; with the colour material."""
    ng, gin, gout = _io_group(name)
    to_points = ng.nodes.new("GeometryNodeMeshToPoints")
    inst = ng.nodes.new("GeometryNodeInstanceOnPoints")
    realize = ng.nodes.new("GeometryNodeRealizeInstances")
    setmat = ng.nodes.new("GeometryNodeSetMaterial")
    setmat.inputs["Material"].default_value = color_material()
    ng.links.new(gin.outputs[0], to_points.inputs["Mesh"])
    ng.links.new(to_points.outputs["Points"], inst.inputs["Points"])
    ng.links.new(instance(ng).outputs["Mesh"], inst.inputs["Instance"])
    if rotation is not None:
        ng.links.new(rotation(ng).outputs["Rotation"], inst.inputs["Rotation"])
    ng.links.new(inst.outputs["Instances"], realize.inputs["Geometry"])
    ng.links.new(realize.outputs["Geometry"], setmat.inputs["Geometry"])
    ng.links.new(setmat.outputs["Geometry"], gout.inputs[0])
    return ng


def voxels_node_group(size):
    """Geometry Nodes: vertices -> cubes of edge ``size`` (realized, so ``Col`` carries over)."""
    def cube(ng):
        node = ng.nodes.new("GeometryNodeMeshCube")
        node.inputs["Size"].default_value = (size, size, size)
        return node
    return _instancing_group("ScanLab Voxels", cube)


def oriented_points_node_group(radius):
    """Geometry Nodes: vertices -> discs of ``radius`` facing the ``scanlab_normal`` attribute
    (oriented points such as PMVS patches; realized, so ``Col`` carries over)."""
    def disc(ng):
        node = ng.nodes.new("GeometryNodeMeshCircle")
        node.fill_type = "NGON"
        node.inputs["Vertices"].default_value = 8
        node.inputs["Radius"].default_value = radius
        return node

    def facing_normal(ng):
        normal = ng.nodes.new("GeometryNodeInputNamedAttribute")
        normal.data_type = "FLOAT_VECTOR"
        normal.inputs["Name"].default_value = NORMAL_ATTRIBUTE
        align = ng.nodes.new("FunctionNodeAlignRotationToVector")
        align.axis = "Z"  # the disc's own normal
        ng.links.new(normal.outputs["Attribute"], align.inputs["Vector"])
        return align
    return _instancing_group("ScanLab Oriented Points", disc, facing_normal)
