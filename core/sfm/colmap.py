"""COLMAP text model of a reconstruction: ``cameras.txt``, ``images.txt``, ``points3D.txt``.

One COLMAP camera per image (PINHOLE, or RADIAL when distortion was estimated). Each image's
NAME is the name of its camera in ``capture.json``. Pixel (0, 0) is the centre of the top-left
pixel in ScanLab (OpenCV) and its corner in COLMAP, hence the 0.5 offsets. Quaternions come from
:mod:`core.io.exchange`.
"""

import os

import numpy as np

from ..errors import FileFormatError, InputError
from ..io.atomic import atomic_folder, atomic_write_bytes
from ..io.exchange import _rotation_to_quaternion, read_text_lines


def write_colmap_model(folder, cameras, points, cam_idx, pt_idx, uv, dist=None, colors=None,
                       errors=None, overwrite=True):
    """Write a COLMAP text model into ``folder`` (created atomically).

    Parameters
    ----------
    folder : str
    cameras : list of core.camera.Camera
        One per image, in image order (IMAGE_ID = index + 1).
    points : (P, 3) array
        World points (POINT3D_ID = index + 1).
    cam_idx, pt_idx : (M,) int
        Image and point of each observation.
    uv : (M, 2) array
        Observed pixel positions (OpenCV convention).
    dist : (C, 2) array, optional
        Radial distortion (k1, k2) per camera; written as COLMAP RADIAL when non-zero.
    colors : (P, 3) array in [0, 1], optional
    errors : (P,) array, optional
        Mean reprojection error of each point (pixels).
    """
    points = np.asarray(points, dtype=np.float64)
    cam_idx = np.asarray(cam_idx, dtype=np.int64)
    pt_idx = np.asarray(pt_idx, dtype=np.int64)
    uv = np.asarray(uv, dtype=np.float64)
    C, P = len(cameras), len(points)
    if len(cam_idx) != len(pt_idx) or uv.shape != (len(cam_idx), 2):
        raise InputError("write_colmap_model: cam_idx, pt_idx and uv must have matching lengths")
    if len(cam_idx) and (cam_idx.max() >= C or pt_idx.max() >= P):
        raise InputError("write_colmap_model: an observation refers to a missing image or point")
    dist = np.zeros((C, 2)) if dist is None else np.broadcast_to(np.asarray(dist, float), (C, 2))
    rgb = np.full((P, 3), 128, dtype=np.int64) if colors is None else \
        np.clip(np.rint(np.asarray(colors, float) * 255), 0, 255).astype(np.int64)
    errors = np.zeros(P) if errors is None else np.asarray(errors, float)

    cams = ["# Camera list with one line of data per camera:",
            "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
            f"# Number of cameras: {C}"]
    imgs = ["# Image list with two lines of data per image:",
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
            "#   POINTS2D[] as (X, Y, POINT3D_ID)",
            f"# Number of images: {C}, mean observations per image: "
            f"{len(cam_idx) / max(C, 1):.1f}"]
    # per-image list of observations; the order within an image gives POINT2D_IDX
    order = np.lexsort((pt_idx, cam_idx))
    ci, pi, ob = cam_idx[order], pt_idx[order], uv[order] + 0.5
    img_ptr = np.searchsorted(ci, np.arange(C + 1))
    point2d_idx = np.arange(len(ci)) - img_ptr[ci]
    for i, cam in enumerate(cameras):                 # loop over images
        fx, fy, cx, cy = (float(v) for v in (cam.K[0, 0], cam.K[1, 1], cam.K[0, 2] + 0.5,
                                             cam.K[1, 2] + 0.5))
        if np.any(dist[i] != 0):
            k1, k2 = (float(v) for v in dist[i])
            cams.append(f"{i + 1} RADIAL {cam.width} {cam.height} {(fx + fy) / 2!r} {cx!r} "
                        f"{cy!r} {k1!r} {k2!r}")
        else:
            cams.append(f"{i + 1} PINHOLE {cam.width} {cam.height} {fx!r} {fy!r} {cx!r} {cy!r}")
        q = _rotation_to_quaternion(cam.R)
        imgs.append(f"{i + 1} {' '.join(repr(float(v)) for v in q)} "
                    f"{' '.join(repr(float(v)) for v in cam.t)} {i + 1} {cam.name}")
        s, e = img_ptr[i], img_ptr[i + 1]
        row = np.column_stack([ob[s:e], pi[s:e] + 1])
        imgs.append(" ".join(f"{x:.4f} {y:.4f} {int(p)}" for x, y, p in row))
    pts = ["# 3D point list with one line of data per point:",
           "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
           f"# Number of points: {P}"]
    by_pt = np.lexsort((ci, pi))
    pt_ptr = np.searchsorted(pi[by_pt], np.arange(P + 1))
    track_img, track_idx = ci[by_pt] + 1, point2d_idx[by_pt]
    for j in range(P):                                 # text formatting, one line per point
        s, e = pt_ptr[j], pt_ptr[j + 1]
        track = " ".join(f"{a} {b}" for a, b in zip(track_img[s:e], track_idx[s:e]))
        x, y, z = points[j].tolist()         # Python floats: repr gives plain numbers
        pts.append(f"{j + 1} {x!r} {y!r} {z!r} {rgb[j, 0]} {rgb[j, 1]} {rgb[j, 2]} "
                   f"{errors[j]:.4f} {track}")
    with atomic_folder(folder, overwrite=overwrite, what="COLMAP model folder") as tmp:
        for name, lines in (("cameras.txt", cams), ("images.txt", imgs), ("points3D.txt", pts)):
            atomic_write_bytes(os.path.join(tmp, name), ("\n".join(lines) + "\n").encode())
    return os.path.abspath(folder)


def read_colmap_points(folder):
    """Points of a COLMAP ``points3D.txt``.

    Returns
    -------
    points : (P, 3) float64
        In file order (world units of the model).
    lengths : (P,) int64
        Track length (observations) of each point.

    Raises
    ------
    FileFormatError
        A missing or malformed file; the message names the file and the line.
    """
    path = os.path.join(folder, "points3D.txt")
    pts, lengths = [], []
    for lineno, ln in enumerate(read_text_lines(path, "COLMAP points"), start=1):
        w = ln.split()
        if not w or w[0].startswith("#"):
            continue
        if len(w) < 8:
            raise FileFormatError(f"{path} line {lineno}: expected POINT3D_ID X Y Z R G B "
                                  "ERROR TRACK...")
        try:
            pts.append([float(v) for v in w[1:4]])
        except ValueError:
            raise FileFormatError(f"{path} line {lineno}: X Y Z must be numbers") from None
        lengths.append((len(w) - 8) // 2)
    return np.array(pts, dtype=np.float64).reshape(-1, 3), np.array(lengths, dtype=np.int64)
