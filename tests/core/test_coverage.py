"""Coverage before the work (core/coverage.py) on surfaces whose answer is known.

A sphere's samples are on a Fibonacci lattice, a deep cup's on its walls and floor, each with
its outward normal; cameras look at the centre (:func:`coverage.viewpoint`). Tolerances are
stated with each check, beside the figure measured when written.
"""

import math

import numpy as np
import pytest

from scanlab.core import coverage, registry
from scanlab.core.errors import InputError


def _sphere(n=30000, radius=1.0, centre=(0.0, 0.0, 0.0)):
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    r = np.sqrt(1.0 - z * z)
    nrm = np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)
    return np.asarray(centre) + radius * nrm, nrm


def _ring(n, elev_deg, distance, centre=(0.0, 0.0, 0.0), radius=1.2, name="c"):
    e = math.radians(elev_deg)
    cams = []
    for k in range(n):
        a = 2 * math.pi * k / n
        eye = np.asarray(centre) + distance * np.array(
            [math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
        cams.append(coverage.viewpoint(f"{name}{elev_deg}_{k}", eye, centre, radius))
    return cams


def _cup(n=60000, r_out=0.3, r_in=0.27, h=1.0, floor=0.1, seed=0):
    """A cylindrical cup standing on z=0, open at the top: outer wall, bottom, rim, inner
    wall and floor, sampled by area, with outward normals. Returns points, normals, part."""
    rng = np.random.default_rng(seed)
    parts = {"outer": 2 * math.pi * r_out * h, "bottom": math.pi * r_out ** 2,
             "rim": math.pi * (r_out ** 2 - r_in ** 2),
             "inner": 2 * math.pi * r_in * (h - floor), "floor": math.pi * r_in ** 2}
    total = sum(parts.values())
    pts, nrm, tag = [], [], []
    for name, area in parts.items():
        m = int(n * area / total)
        a = rng.uniform(0, 2 * math.pi, m)
        c, s = np.cos(a), np.sin(a)
        if name in ("outer", "inner"):
            r = r_out if name == "outer" else r_in
            z = rng.uniform(0.0 if name == "outer" else floor, h, m)
            p = np.stack([r * c, r * s, z], 1)
            q = np.stack([c, s, np.zeros(m)], 1) * (1 if name == "outer" else -1)
        else:
            lo, hi = (r_in, r_out) if name == "rim" else (0.0, r_out if name == "bottom" else r_in)
            r = np.sqrt(rng.uniform(lo ** 2, hi ** 2, m))
            z = {"bottom": 0.0, "rim": h, "floor": floor}[name]
            p = np.stack([r * c, r * s, np.full(m, z)], 1)
            q = np.tile([0.0, 0.0, -1.0 if name == "bottom" else 1.0], (m, 1))
        pts.append(p)
        nrm.append(q)
        tag += [name] * m
    return np.concatenate(pts), np.concatenate(nrm), np.array(tag)


def test_one_ring_sees_the_band_of_a_sphere():
    """A far ring at the equator, 60 deg limit: the band |elevation| < 60 deg of the normals,
    sin(60 deg) = 86.6 % of a sphere's area (measured 85.5 %: the 5 deg steps between cameras)."""
    pts, nrm = _sphere()
    cams = _ring(72, 0.0, 40.0)
    res = coverage.predict(pts, nrm, [(cams, [])], {"min_views": 1, "max_angle_deg": 60.0},
                           (0, 0, 0), "ring")
    assert res["share"] == pytest.approx(math.sin(math.radians(60)), abs=0.015)
    assert "facing" in res["hint"] and "add a ring" in res["hint"]


def test_three_rings_see_all_of_a_sphere():
    """Rings at -50, 0 and 50 deg, 3 cameras within 60 deg: the whole sphere (measured 100 %);
    a single ring at 30 deg leaves the underside (measured 65 %) and is told to add a lower
    ring."""
    pts, nrm = _sphere()
    cams = _ring(24, -50.0, 6.0) + _ring(24, 0.0, 6.0) + _ring(24, 50.0, 6.0)
    rule = {"min_views": 3, "max_angle_deg": 60.0}
    full = coverage.predict(pts, nrm, [(cams, [])], rule, (0, 0, 0), "ring")
    assert full["share"] > 0.99 and full["hint"] == ""
    one = coverage.predict(pts, nrm, [(_ring(24, 30.0, 6.0), [])], rule, (0, 0, 0), "ring")
    assert one["share"] < 0.8
    assert "mostly facing down: add a ring at -" in one["hint"]
    assert "--set rings=2 second_elevation_deg=-" in one["hint"]


def test_convex_visibility_is_the_facing_test():
    """On a convex sphere nothing occludes: a camera sees a sample exactly when the direction
    to it lies within the angle limit of the normal (peer: that test in numpy; measured
    agreement 100 %)."""
    pts, nrm = _sphere(20000)
    eyes = [np.array([3.0, 0.5, 0.2]), np.array([-0.4, 2.5, 1.5]), np.array([0.0, 0.0, -4.0])]
    cams = [coverage.viewpoint(f"v{i}", e, (0, 0, 0), 1.05) for i, e in enumerate(eyes)]
    seen = coverage.visibility(pts, nrm, cams, 70.0)
    for k, e in enumerate(eyes):
        d = e - pts
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        facing = np.sum(d * nrm, axis=1) >= math.cos(math.radians(70.0))
        assert np.mean(seen[:, k] == facing) > 0.995


def test_occluded_samples_are_not_seen():
    """A small sphere behind a big one, on the camera's axis: hidden (measured 0 % seen);
    moved aside: seen as the facing test says (measured 39.35 % both)."""
    big, big_n = _sphere(20000, 1.0)
    small, small_n = _sphere(4000, 0.3, centre=(-2.0, 0.0, 0.0))
    cam = coverage.viewpoint("c", (5.0, 0.0, 0.0), (-0.5, 0.0, 0.0), 3.5)
    seen = coverage.visibility(np.vstack([big, small]), np.vstack([big_n, small_n]), [cam])
    assert seen[len(big):, 0].mean() < 0.01
    moved = small + [0.0, 2.5, 0.0]
    seen = coverage.visibility(np.vstack([big, moved]), np.vstack([big_n, small_n]), [cam])
    d = np.array([5.0, 0.0, 0.0]) - moved
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    facing = np.sum(d * small_n, axis=1) >= math.cos(math.radians(80.0))
    assert seen[len(big):, 0].mean() == pytest.approx(facing.mean(), abs=0.02)


def test_a_turntable_cannot_see_into_a_deep_cup():
    """A cup 0.9 deep and 0.54 wide inside, cameras at 30 deg: a ray over the rim drops
    0.54 tan(30 deg) = 0.31, so the floor and the inner wall deeper than that are never seen
    (measured 0.3 % of the floor, at its edge), the outside is (measured 100 %); a silhouette
    method recovers nothing inside (the inside is 44 % of the cup);
    the hint asks for a higher ring, and a ring at 75 deg sees the floor."""
    pts, nrm, part = _cup()
    centre = (0.0, 0.0, 0.5)
    cams = _ring(24, 30.0, 4.0, centre=centre, radius=0.6)
    rule = registry.coverage_rule("space_carving", "turntable")
    assert rule["min_views"] == 3 and rule["max_angle_deg"] == 60.0
    seen = coverage.visibility(pts, nrm, cams, 89.0)
    deep = (part == "inner") & (pts[:, 2] < 1.0 - 0.35)
    assert seen[part == "floor"].any(axis=1).mean() < 0.01
    assert seen[deep].any(axis=1).mean() < 0.01
    assert rule["from_hull"] is True  # it keeps what the visual hull got right
    res = coverage.predict(pts, nrm, [(cams, [])], rule, centre, "turntable")
    views = coverage.predict(pts, nrm, [(cams, [])], dict(rule, from_hull=False), centre,
                             "turntable")
    ok = coverage.recoverable(coverage.visibility(pts, nrm, cams, 60.0), rule, len(cams))
    assert ok[part == "outer"].mean() > 0.97
    assert views["share"] == pytest.approx(ok.mean(), abs=1e-9)
    assert views["share"] <= res["share"] < 1.0 - 0.9 * (part == "floor").mean()
    assert "inside a cavity: add a ring at 60 deg" in res["hint"]
    assert "second_ring=true" in res["hint"]
    hull = coverage.predict(pts, nrm, [(cams, [])], registry.coverage_rule("visual_hull", "turntable"),
                            centre, "turntable")
    inside = (part == "inner") | (part == "floor")
    assert hull["share"] <= 1.0 - inside.mean() + 0.01
    assert "silhouettes never see into it" in hull["hint"]
    high = _ring(24, 75.0, 4.0, centre=centre, radius=0.6)
    seen = coverage.visibility(pts, nrm, high, 60.0)
    assert seen[part == "floor"].sum(axis=1).mean() >= 3


def test_emitters_and_setups():
    """Active rule: camera and emitter must both see a sample (the facing test of both,
    measured 7.33 % both); a second pose of the object (a turned setup) adds its share."""
    pts, nrm = _sphere(20000)
    cam = coverage.viewpoint("cam", (4.0, 0.0, 0.0), (0, 0, 0), 1.05)
    proj = coverage.viewpoint("proj", (0.0, 4.0, 0.0), (0, 0, 0), 1.05)
    rule = {"min_views": 1, "reference": True, "min_emitters": 1, "max_angle_deg": 80.0}
    res = coverage.predict(pts, nrm, [([cam], [proj])], rule, (0, 0, 0), "structured_light")

    def facing(eye):
        d = np.asarray(eye) - pts
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.sum(d * nrm, axis=1) >= math.cos(math.radians(80.0))
    both = facing((4, 0, 0)) & facing((0, 4, 0))
    assert res["share"] == pytest.approx(both.mean(), abs=0.005)
    assert "from one side" in res["hint"]
    cam2 = coverage.viewpoint("cam", (-4.0, 0.0, 0.0), (0, 0, 0), 1.05)
    proj2 = coverage.viewpoint("proj", (0.0, -4.0, 0.0), (0, 0, 0), 1.05)
    two = coverage.predict(pts, nrm, [([cam], [proj]), ([cam2], [proj2])], rule, (0, 0, 0),
                           "laser_sheet")
    assert two["share"] == pytest.approx(2 * both.mean(), abs=0.01)


def test_bad_input():
    pts, nrm = _sphere(100)
    cam = coverage.viewpoint("c", (3.0, 0, 0), (0, 0, 0), 1.0)
    with pytest.raises(InputError, match="100 points but 99 normals"):
        coverage.visibility(pts, nrm[:99], [cam])
    with pytest.raises(InputError, match="inside the object"):
        coverage.viewpoint("c", (0.5, 0, 0), (0, 0, 0), 1.0)


def test_registry_needs_are_declared_consistently():
    """Every declared need names a registered method that fits the rig and settings the rig
    has; every method of every rig resolves to a rule."""
    registry.methods()  # loads the families (and core/rigs.py's declarations)
    for (method, rig), need in registry._NEEDS.items():
        if method == "*":  # every method of the rig
            assert registry.methods(rig=rig), rig
        else:
            assert rig in registry.get(method).rigs, (method, rig)
        names = {p.name for p in registry.rig(rig)["params"]}
        assert set(need["settings"]) <= names, (method, rig)
    for kind in registry.rigs():
        for m in registry.methods(rig=kind):
            rule = registry.coverage_rule(m.name, kind)
            assert rule["min_views"] >= 1 and 0 < rule["max_angle_deg"] <= 90
    # a method parameter named in a rule follows the parameter
    assert registry.coverage_rule("pmvs", "ring", registry.get("pmvs").resolve(
        {"min_views": 5}))["min_views"] == 5


def test_fit_rig_keeps_what_was_set_by_hand():
    need = registry.capture_needs("example_based", "light_dome")
    assert need["settings"].get("reference_spheres") is True
    settings, chosen, warnings = registry.fit_rig("example_based", "light_dome", {})
    assert chosen == {"reference_spheres": True} and settings["reference_spheres"] is True
    settings, chosen, warnings = registry.fit_rig("example_based", "light_dome",
                                                  {"reference_spheres": False})
    assert settings["reference_spheres"] is False and chosen == {}
    assert len(warnings) == 1 and "reference_spheres=False was set by hand, kept" in warnings[0]
    assert registry.fit_rig("ssd", "stereo", {"samples": 4})[2] == []


@pytest.mark.parametrize("rings,measured", [(((12, 40.0), (12, -25.0)), 0.936),
                                            (((24, 30.0),), 0.869)])
def test_visual_hull_prediction_against_the_visual_hull(rings, measured):
    """Peer: the visual hull itself, run on the ray-cast sphere with a pit (a dish no
    silhouette shows). The predicted share is the completeness it reaches, within 3 points
    (measured 93.6 % against 93.0 % predicted on two rings, 86.9 % against 85.4 % on one)."""
    from scanlab.core.metrics import accuracy_completeness
    from ..scenes.multiview import SpherePit, synthetic_capture
    scene = SpherePit(pit_radius=0.5)
    cap = synthetic_capture(scene, rings=rings)
    surf = cap.surface_points()
    c, pc = np.asarray(scene.center), np.asarray(scene.pit_center)
    nrm = (surf - c) / np.linalg.norm(surf - c, axis=1, keepdims=True)
    pit = np.abs(np.linalg.norm(surf - pc, axis=1) - scene.pit_radius) < 1e-9
    nrm[pit] = (pc - surf[pit]) / scene.pit_radius  # out of the solid: towards the pit centre
    m = registry.get("visual_hull")
    hull = m.run(cap, m.resolve({}))
    got = accuracy_completeness(hull.surface_points().points, surf, cap.diagonal)["completeness"]
    assert got == pytest.approx(measured, abs=0.01)
    pred = coverage.predict(surf, nrm, [(cap.cameras, [])],
                            registry.coverage_rule("visual_hull", "ring"), c, "ring")
    assert pred["share"] == pytest.approx(got, abs=0.03)


def test_fit_rig_for_a_concave_object_on_a_ring():
    """pmvs on a ring gets a ring below and one above (the layout the coverage predicts 90 %
    for on the cup, against 66 % on the default ring); a layout value set by hand replaces the
    choice silently, a requirement set by hand is kept with a warning."""
    settings, chosen, warnings = registry.fit_rig("pmvs", "ring", {})
    assert chosen == {"rings": 2, "elevation_deg": -30.0, "second_elevation_deg": 60.0,
                      "views": 16, "resolution_x": 320, "resolution_y": 240} and warnings == []
    settings, chosen, warnings = registry.fit_rig("pmvs", "ring", {"views": 40})
    assert settings["views"] == 40 and "views" not in chosen and warnings == []
    assert registry.fit_rig("space_carving", "ring", {})[1]["rings"] == 6
    settings, chosen, warnings = registry.fit_rig("pmvs", "ring", {"rings": 1})
    assert settings["rings"] == 1 and "rings" not in chosen
    assert warnings == [f"rig ring: rings=1 was set by hand, kept; pmvs needs rings>=2 "
                        f"({registry.capture_needs('pmvs', 'ring')['why']})"]
    # a method that needs nothing beyond the rig's defaults changes nothing
    assert registry.fit_rig("tof", "tof", {}) == ({}, {}, [])
    # what every method of a rig needs: stereo at 320x240 unless a resolution is given
    assert registry.fit_rig("dp", "stereo", {})[1] == {"resolution_x": 320, "resolution_y": 240}
    assert registry.fit_rig("dp", "stereo", {"resolution_x": 200, "resolution_y": 150}) == (
        {"resolution_x": 200, "resolution_y": 150}, {}, [])
