"""The zoo (addon/assets.py ZOO): procedural objects unlike the demo, each probing a weakness.

Each is checked for what it claims to be: a closed surface wound outwards (positive signed
volume), its topology (Euler characteristic 2 - 2 genus), its size and place, and the
coverage that the default rigs leave on it (core/coverage.py).
"""

import numpy as np
import pytest

#: name -> (Euler characteristic, (min, max) bounding-box diagonal in metres, centre or None)
EXPECTED = {
    "knot": (0, (0.9, 1.6), None),           # a tube: genus 1
    "deep_cup": (2, (1.0, 1.5), None),
    "pebble": (2, (1.0, 1.6), None),
    "pretzel": (-4, (1.8, 2.4), None),       # genus 3
    "gem": (2, (1.4, 1.7), None),
    "tiny": (2, (0.03, 0.07), (40.0, 25.0, 3.0)),
    "huge": (2, (40.0, 90.0), (-500.0, 300.0, 20.0)),
    "glossy": (2, (1.3, 2.2), None),
}


def _mesh(obj):
    import bpy
    dg = bpy.context.evaluated_depsgraph_get()
    me = obj.evaluated_get(dg).to_mesh()
    me.calc_loop_triangles()
    co = np.empty(len(me.vertices) * 3)
    me.vertices.foreach_get("co", co)
    tri = np.empty(len(me.loop_triangles) * 3, np.int64)
    me.loop_triangles.foreach_get("vertices", tri)
    counts = len(me.vertices), len(me.edges), len(me.polygons)
    obj.evaluated_get(dg).to_mesh_clear()
    M = np.array(obj.matrix_world)
    return co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3], tri.reshape(-1, 3), counts


def test_the_zoo_has_eight_objects_unlike_the_demo():
    from scanlab.addon import assets
    assert set(assets.ZOO) == set(EXPECTED)
    assert set(assets.ZOO) <= set(assets.ASSETS)


@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_zoo_object_is_what_it_claims(empty_scene, name):
    from scanlab.addon import assets
    obj = assets.build_asset(name)
    assert obj.pass_index == assets.OBJECT_PASS_INDEX and len(obj.data.materials) == 1
    co, tri, (v, e, f) = _mesh(obj)
    chi, (dmin, dmax), centre = EXPECTED[name]
    assert v - e + f == chi
    a, b, c = co[tri[:, 0]], co[tri[:, 1]], co[tri[:, 2]]
    lo, hi = co.min(axis=0), co.max(axis=0)
    volume = np.einsum("ij,ij->i", a - lo, np.cross(b - lo, c - lo)).sum() / 6.0
    assert volume > 0  # closed and wound outwards: the normals point out
    diag = float(np.linalg.norm(hi - lo))
    assert dmin < diag < dmax, diag
    if centre is not None:
        assert np.allclose((lo + hi) / 2, centre, atol=0.1 * diag)


def test_the_default_ring_leaves_the_inside_of_the_deep_cup(empty_scene):
    """Coverage on the zoo: the default ring (24 views at 30 deg) lets space carving recover
    all of the knot but not the deep cup's inside (measured: knot 100 %, deep cup 58 %)."""
    from scanlab.addon import assets, rigs, scene
    shares = {}
    for name in ("knot", "deep_cup"):
        scene.reset_scene()
        root = rigs.add_rig("ring", assets.build_asset(name))
        shares[name] = rigs.predict_coverage(root, {"space_carving": None})["space_carving"]
    assert shares["knot"]["share"] > 0.95
    assert shares["deep_cup"]["share"] < 0.7 and "cavity" in shares["deep_cup"]["hint"]
