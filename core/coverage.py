"""Coverage before the work: which share of an object's surface a rig lets a method recover.

A method recovers a surface point only where enough of the rig's viewpoints see it: cameras
for image matching and carving, the projector, laser or lamp for active methods, the lights
for photometric stereo. :func:`visibility` tells, for sample points with normals on the true
surface, which viewpoints see each point unoccluded and within an angle of its normal (a
splatted z-buffer of the points themselves per viewpoint, in numba); :func:`predict` applies a
method's rule (:func:`scanlab.core.registry.coverage_rule`, declared in ``core/rigs.py``) and
:func:`hint` turns the unseen part into advice ("add a ring at -30 deg").

A rule is a dict: ``min_views`` cameras must see a point within ``max_angle_deg`` of its
normal (``reference``: the first camera among them, the one a depth or normal map is made
for), ``min_emitters`` of the emitters too. A silhouette method (``silhouette``) recovers
a point where the visual hull comes within ``tolerance`` (a fraction of the bounding-box
diagonal, as completeness counts) of it: where some view's silhouette excludes the point that
far out along the normal (concavities stay unrecovered); a method that carves from the visual
hull (``from_hull``) keeps what the hull got right and adds what its views recover.
"""

import math

import numba
import numpy as np

from .camera import Camera
from .errors import InputError

#: Longest side of the z-buffer each viewpoint is tested with (pixels): coverage is a share of
#: the surface, not a per-pixel figure, so a coarse buffer answers as well and fast.
BUFFER_SIZE = 160


@numba.njit(cache=True, nogil=True, parallel=True)
def _visibility_kernel(points, normals, Ks, Rs, ts, sizes, centers, spacing, cos_limit, hull_offset):
    n = points.shape[0]
    nv = Ks.shape[0]
    seen = np.zeros((n, nv), np.bool_)
    for v in numba.prange(nv):
        w, h = sizes[v, 0], sizes[v, 1]
        fx, fy, cx, cy = Ks[v, 0, 0], Ks[v, 1, 1], Ks[v, 0, 2], Ks[v, 1, 2]
        zbuf = np.full((h, w), np.inf)
        us = np.empty(n)
        vs = np.empty(n)
        zs = np.empty(n)
        for i in range(n):
            x = Rs[v, 0, 0] * points[i, 0] + Rs[v, 0, 1] * points[i, 1] + Rs[v, 0, 2] * points[i, 2] + ts[v, 0]
            y = Rs[v, 1, 0] * points[i, 0] + Rs[v, 1, 1] * points[i, 1] + Rs[v, 1, 2] * points[i, 2] + ts[v, 1]
            z = Rs[v, 2, 0] * points[i, 0] + Rs[v, 2, 1] * points[i, 1] + Rs[v, 2, 2] * points[i, 2] + ts[v, 2]
            zs[i] = z
            if z <= 1e-12:
                us[i] = -1e9
                vs[i] = -1e9
                continue
            u = fx * x / z + cx
            vv = fy * y / z + cy
            us[i] = u
            vs[i] = vv
            # splat a disc of the sample spacing: the samples then close the surface
            r = max(0.5, fx * spacing / z)
            ri = int(math.ceil(r))
            u0, v0 = int(round(u)), int(round(vv))
            for dv in range(-ri, ri + 1):
                py = v0 + dv
                if py < 0 or py >= h:
                    continue
                for du in range(-ri, ri + 1):
                    px = u0 + du
                    if px < 0 or px >= w or du * du + dv * dv > r * r + 0.5:
                        continue
                    if z < zbuf[py, px]:
                        zbuf[py, px] = z
        if hull_offset > 0:  # silhouettes: does this view carve beside the sample?
            for i in range(n):
                qx = points[i, 0] + hull_offset * normals[i, 0]
                qy = points[i, 1] + hull_offset * normals[i, 1]
                qz = points[i, 2] + hull_offset * normals[i, 2]
                x = Rs[v, 0, 0] * qx + Rs[v, 0, 1] * qy + Rs[v, 0, 2] * qz + ts[v, 0]
                y = Rs[v, 1, 0] * qx + Rs[v, 1, 1] * qy + Rs[v, 1, 2] * qz + ts[v, 1]
                z = Rs[v, 2, 0] * qx + Rs[v, 2, 1] * qy + Rs[v, 2, 2] * qz + ts[v, 2]
                if z <= 1e-12:
                    continue
                u0, v0 = int(round(fx * x / z + cx)), int(round(fy * y / z + cy))
                if u0 < 0 or u0 >= w or v0 < 0 or v0 >= h or zbuf[v0, u0] == np.inf:
                    seen[i, v] = True
            continue
        for i in range(n):
            z = zs[i]
            if z <= 1e-12:
                continue
            u0, v0 = int(round(us[i])), int(round(vs[i]))
            if u0 < 0 or u0 >= w or v0 < 0 or v0 >= h:
                continue
            dx = centers[v, 0] - points[i, 0]
            dy = centers[v, 1] - points[i, 1]
            dz = centers[v, 2] - points[i, 2]
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            c = (normals[i, 0] * dx + normals[i, 1] * dy + normals[i, 2] * dz) / max(dist, 1e-300)
            if c < cos_limit:
                continue
            # a surface seen at angle a rises tan(a) spacings over one splat radius (capped at
            # 76 deg, so a thin part's far side never passes for its near side)
            tan_a = math.sqrt(max(0.0, 1.0 - c * c)) / max(c, 0.25)
            if z <= zbuf[v0, u0] + spacing * (2.0 + tan_a):
                seen[i, v] = True
    return seen


def _buffer_camera(cam):
    """``cam`` scaled to a buffer of at most :data:`BUFFER_SIZE` pixels a side."""
    s = min(1.0, BUFFER_SIZE / max(cam.width, cam.height))
    K = cam.K.copy()
    K[:2] *= s
    K[0, 2] = (cam.K[0, 2] + 0.5) * s - 0.5
    K[1, 2] = (cam.K[1, 2] + 0.5) * s - 0.5
    return K, max(1, int(round(cam.width * s))), max(1, int(round(cam.height * s)))


def sample_spacing(points):
    """Typical distance between neighbouring surface samples (metres): 1.5 x the median
    nearest-neighbour distance of (N, 3) ``points``."""
    from scipy.spatial import cKDTree
    pts = np.asarray(points, np.float64)
    if len(pts) < 2:
        return 0.0
    d, _ = cKDTree(pts).query(pts, k=2)
    return 1.5 * float(np.median(d[:, 1]))


def visibility(points, normals, viewpoints, max_angle_deg=80.0, spacing=None, hull_offset=0.0):
    """Which viewpoints see each surface sample, unoccluded and within an angle of its normal.

    Parameters
    ----------
    points : (N, 3) float
        Samples on the true surface (world metres), dense enough to hide what they occlude
        (a few tens of thousands for an object).
    normals : (N, 3) float
        Outward unit normals of the samples.
    viewpoints : list of Camera
        Cameras, and emitters given as cameras at their position looking at the object
        (:func:`viewpoint`). Orthographic cameras are not supported.
    max_angle_deg : float
        Largest angle between a sample's normal and the direction to the viewpoint.
    spacing : float, optional
        Sample spacing (metres; default :func:`sample_spacing`): the splat radius and the
        depth tolerance of the occlusion test.
    hull_offset : float
        0, or (metres): instead of visibility, whether the point ``hull_offset`` out along
        each sample's normal projects outside the view's silhouette, i.e. whether the view
        carves the visual hull to within that distance of the sample.

    Returns
    -------
    seen : (N, V) bool
    """
    pts = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    nrm = np.ascontiguousarray(normals, np.float64).reshape(-1, 3)
    if pts.shape != nrm.shape:
        raise InputError(f"coverage: {len(pts)} points but {len(nrm)} normals")
    if not len(viewpoints):
        return np.zeros((len(pts), 0), bool)
    for c in viewpoints:
        if c.model != "perspective":
            raise InputError(f"coverage: camera {c.name!r} is {c.model}; only perspective "
                             "viewpoints are supported")
    if spacing is None:
        spacing = sample_spacing(pts)
    Ks, sizes = [], []
    for c in viewpoints:
        K, w, h = _buffer_camera(c)
        Ks.append(K)
        sizes.append((w, h))
    Ks = np.array(Ks, np.float64)
    Rs = np.array([c.R for c in viewpoints], np.float64)
    ts = np.array([c.t for c in viewpoints], np.float64)
    centers = np.array([c.center for c in viewpoints], np.float64)
    return _visibility_kernel(pts, nrm, Ks, Rs, ts, np.array(sizes, np.int64), centers,
                              float(spacing), math.cos(math.radians(max_angle_deg)),
                              float(hull_offset))


def viewpoint(name, eye, centre, radius, size=BUFFER_SIZE):
    """A square perspective camera at ``eye`` looking at ``centre`` whose view holds a sphere
    of ``radius``: an emitter (projector, laser, lamp, light) as a viewpoint.

    A distant light (a sun) is a viewpoint far along its direction (e.g. 100 radii)."""
    eye = np.asarray(eye, np.float64)
    centre = np.asarray(centre, np.float64)
    f = centre - eye
    dist = float(np.linalg.norm(f))
    if dist <= radius:
        raise InputError(f"coverage: viewpoint {name!r} lies inside the object's sphere")
    f /= dist
    up = np.array([0.0, 0.0, 1.0]) if abs(f[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    x = np.cross(f, up)
    x /= np.linalg.norm(x)
    y = np.cross(f, x)  # OpenCV: y down
    R = np.stack([x, y, f])
    half = math.asin(min(1.0, radius / dist)) * 1.05
    focal = (size / 2.0) / math.tan(half)
    K = np.array([[focal, 0.0, size / 2.0 - 0.5], [0.0, focal, size / 2.0 - 0.5], [0, 0, 1.0]])
    return Camera(name, size, size, K, R, -R @ eye)


def recoverable(seen, rule, n_cameras):
    """Which samples a method recovers under ``rule``, from :func:`visibility` of the rig's
    cameras followed by its emitters.

    Parameters
    ----------
    seen : (N, C + E) bool
        Visibility of the ``n_cameras`` cameras (first) and the emitters (after them).
    rule : dict
        ``min_views`` (cameras that must see a point), ``reference`` (True: the first camera,
        the one a depth map or normal map is made for, must be among them), ``min_emitters``
        (emitters that must see it too).

    Returns
    -------
    (N,) bool
    """
    cams = seen[:, :n_cameras]
    ok = cams.sum(axis=1) >= int(rule.get("min_views", 1))
    if rule.get("reference"):
        ok &= cams[:, 0] if n_cameras else False
    emitters = int(rule.get("min_emitters", 0))
    if emitters:
        ok &= seen[:, n_cameras:].sum(axis=1) >= emitters
    return ok


#: How each all-round rig adds a ring at elevation W (the hint's ``--set``).
_ADD_RING = {"ring": "--set rings=2 second_elevation_deg={w:.0f}",
             "turntable": "--set second_ring=true second_elevation_deg={w:.0f}",
             "orbit": "--set elevation_deg={w:.0f}, or a second orbit"}


def hint(points, normals, recovered, centre, rig_kind, cameras=None, rule=None):
    """One line of advice about the surface a rig leaves unrecovered, or "" (under 5 %).

    The unrecovered normals say where a viewpoint is missing: facing into a cavity or up, a
    higher ring; facing down, a lower one; a one-sided rig is told to turn (``--fuse`` with
    ``--views``); a silhouette method (``rule["silhouette"]``) cannot recover a cavity at all.

    Parameters
    ----------
    points, normals : (N, 3)
    recovered : (N,) bool
    centre : (3,)
        Object centre (metres).
    rig_kind : str
    cameras : list of Camera, optional
        The rig's cameras (their elevations place the advised ring).
    rule : dict, optional
        The method's coverage rule.
    """
    miss = ~np.asarray(recovered, bool)
    if not len(miss) or miss.mean() < 0.05:
        return ""
    n = np.asarray(normals, np.float64)[miss]
    p = np.asarray(points, np.float64)[miss]
    centre = np.asarray(centre, np.float64)
    inward = np.sum(n * (centre - p), axis=1) > 0  # facing the inside: a cavity
    elev = np.degrees(np.arcsin(np.clip(n[:, 2], -1, 1)))
    share = f"{miss.mean() * 100:.0f} % of the surface is not recoverable"
    if rule and rule.get("silhouette") and inward.mean() > 0.5:
        return (f"{share}, mostly inside a cavity: silhouettes never see into it; use a "
                "photo-consistency method (space_carving, pmvs)")
    if rig_kind not in _ADD_RING:
        return (f"{share} from one side: scan it from several sides (--fuse tsdf --views 4) "
                "or use an all-round rig (ring, turntable)")
    cam_elev = []
    for c in cameras or ():
        d = c.center - centre
        cam_elev.append(math.degrees(math.asin(np.clip(d[2] / max(np.linalg.norm(d), 1e-300),
                                                       -1, 1))))
    top = max(cam_elev) if cam_elev else 30.0
    low = min(cam_elev) if cam_elev else 30.0
    how = _ADD_RING[rig_kind]
    if inward.mean() > 0.5:
        want = min(80.0, 15 * round((top + 30) / 15))
        if want <= top + 5:
            return (f"{share}, mostly inside a cavity: more views at high elevation "
                    "(views; rings) see deeper into it")
        return (f"{share}, mostly inside a cavity: add a ring at {want:.0f} deg "
                f"({how.format(w=want)})")
    med = float(np.median(elev))
    if med < -10:
        want = max(-75.0, 15 * round(min(med, low - 50) / 15))
        return f"{share}, mostly facing down: add a ring at {want:.0f} deg ({how.format(w=want)})"
    if med > 10:
        want = min(80.0, 15 * round(max(med, top + 30) / 15))
        return f"{share}, mostly facing up: add a ring at {want:.0f} deg ({how.format(w=want)})"
    return f"{share}: more views (views) or rings between {low:.0f} and {top:.0f} deg"


def predict(points, normals, setups, rule, centre, rig_kind, spacing=None):
    """Share of the surface a method can recover with a rig's cameras and emitters.

    Parameters
    ----------
    points, normals : (N, 3)
        Samples of the true surface (world metres) and their outward unit normals.
    setups : list of (cameras, emitters)
        One entry per pose of the object (one for most rigs; a rig that turns the object
        between sweeps has one per turn, in the object's rest frame). ``cameras``: list of
        Camera, the reference first; ``emitters``: projector, laser, lamps or lights as
        viewpoints (:func:`viewpoint`). A point counts when one setup recovers it.
    rule : dict
        ``max_angle_deg``, ``min_views``, ``reference``, ``min_emitters``, ``silhouette``,
        ``from_hull``, ``tolerance`` (module docstring).
    centre : (3,)
        Object centre (metres; for the hint).
    rig_kind : str

    Returns
    -------
    dict
        ``share`` (0..1 of the samples), ``rule`` (as given), ``hint`` (str, "" when less than
        5 % is missing).
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    ok = np.zeros(len(pts), bool)
    if spacing is None:
        spacing = sample_spacing(pts)
    diagonal = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))) if len(pts) else 0.0
    all_cams = []
    for cameras, emitters in setups:
        cameras, emitters = list(cameras), list(emitters)
        all_cams += cameras
        if rule.get("silhouette") or rule.get("from_hull"):
            # the splats widen each silhouette by about one spacing
            offset = float(rule.get("tolerance", 0.01)) * diagonal + spacing
            ok |= visibility(pts, normals, cameras, 90.0, spacing, offset).any(axis=1)
            if rule.get("silhouette"):
                continue
        seen = visibility(pts, normals, cameras + emitters, rule.get("max_angle_deg", 80.0),
                          spacing)
        ok |= recoverable(seen, rule, len(cameras))
    return {"share": float(ok.mean()) if len(ok) else 0.0, "rule": dict(rule),
            "hint": hint(pts, normals, ok, centre, rig_kind, all_cams, rule)}
