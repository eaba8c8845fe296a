"""Captures to and from other tools' formats.

Export: COLMAP text model (``cameras.txt``, ``images.txt``, ``points3D.txt`` + images),
nerfstudio ``transforms.json``, Middlebury 2014 stereo folder (``im0.png``, ``im1.png``,
``calib.txt``, ``disp0.pfm``).

Import: a Middlebury folder, or a folder of photographs with a ``calibration.json``::

    {"rig": "ring",                                  # any rig kind the methods accept
     "cameras": [{"name": "cam0", "image": "cam0.jpg",  # image file inside the folder
                  "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
                  "R": [[...], [...], [...]], "t": [tx, ty, tz],   # x_cam = R X + t
                  "mask": "cam0_mask.png"}],          # optional object mask (white = object)
     "bounds_min": [x, y, z], "bounds_max": [x, y, z]}  # optional: where the object is

Width and height come from the images. Pixel (0, 0) is the centre of the top-left pixel (OpenCV);
COLMAP's convention puts it at (0.5, 0.5), which the export accounts for.
"""

import json
import os
import re

import numpy as np

from ..camera import Camera, intrinsics
from ..capture import Capture, CaptureWriter
from ..errors import CaptureError, FileFormatError, InputError, ScanLabError
from .atomic import atomic_folder, atomic_write_bytes, check_output, safe_join
from .images import linear_to_srgb, read_image, write_png
from .pfm import read_pfm, write_pfm

FORMATS = ("colmap", "nerfstudio", "middlebury")


def _rotation_to_quaternion(R):
    """(3, 3) rotation -> (w, x, y, z) unit quaternion (COLMAP's order)."""
    m = np.asarray(R, dtype=np.float64)
    tr = np.trace(m)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0] * 4
        q[0] = (m[k, j] - m[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (m[j, i] + m[i, j]) / s
        q[1 + k] = (m[k, i] + m[i, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)


def quaternion_to_rotation(q):
    """(w, x, y, z) -> (3, 3) rotation."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _first_image(cap, cam):
    idx = cap.frames_of(cam.name)
    if not idx:
        raise CaptureError(f"camera {cam.name!r} has no frame to export")
    return cap.image(idx[0])


def _display(img):
    return linear_to_srgb(np.clip(img, 0, 1))


def export_capture(capture_dir, fmt, out, overwrite=False):
    """Export a capture folder to ``fmt`` (one of :data:`FORMATS`) in the new folder ``out``."""
    if fmt not in FORMATS:
        raise ScanLabError(f"unknown export format {fmt!r}; use one of {', '.join(FORMATS)}")
    check_output(out, [capture_dir], overwrite, "export folder")
    cap = Capture.load(capture_dir)
    with atomic_folder(out, overwrite=overwrite, what="export folder",
                       inputs=[capture_dir]) as tmp:
        {"colmap": _export_colmap, "nerfstudio": _export_nerfstudio,
         "middlebury": _export_middlebury}[fmt](cap, tmp)
    return os.path.abspath(out)


def _export_colmap(cap, folder):
    os.makedirs(os.path.join(folder, "images"))
    cams, imgs = ["# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"], \
        ["# IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME", "# POINTS2D[] (none)"]
    for i, cam in enumerate(cap.cameras, start=1):
        fx, fy, cx, cy = (float(v) for v in (cam.K[0, 0], cam.K[1, 1], cam.K[0, 2] + 0.5,
                                             cam.K[1, 2] + 0.5))
        cams.append(f"{i} PINHOLE {cam.width} {cam.height} {fx!r} {fy!r} {cx!r} {cy!r}")
        q = _rotation_to_quaternion(cam.R)
        imgs.append(f"{i} {' '.join(repr(float(v)) for v in q)} "
                    f"{' '.join(repr(float(v)) for v in cam.t)} {i} {cam.name}")
        imgs.append("")
        write_png(os.path.join(folder, "images", f"{cam.name}.png"), _display(_first_image(cap, cam)))
    for name, lines in (("cameras.txt", cams), ("images.txt", imgs),
                        ("points3D.txt", ["# POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[]"])):
        atomic_write_bytes(os.path.join(folder, name), ("\n".join(lines) + "\n").encode())


def read_text_lines(path, what):
    """The lines of a small text file (COLMAP model, calibration), read safely.

    Raises :class:`FileFormatError` naming the file when it is missing, not UTF-8, or larger
    than 256 MB.
    """
    try:
        if os.path.getsize(path) > 256 * 1024 ** 2:
            raise FileFormatError(f"{path}: {what} is larger than 256 MB")
        with open(path, encoding="utf-8") as f:
            return f.read().splitlines()
    except OSError as err:
        raise FileFormatError(f"cannot read {what} {path}: {err.strerror}") from None
    except UnicodeDecodeError:
        raise FileFormatError(f"{path}: {what} is not UTF-8 text") from None


def _colmap_numbers(words, kind, path, lineno, field):
    try:
        v = np.array([kind(x) for x in words], dtype=np.float64)
    except ValueError:
        raise FileFormatError(f"{path} line {lineno}: {field} must be numbers, got "
                              f"{' '.join(words)!r}") from None
    if not np.all(np.isfinite(v)):
        raise FileFormatError(f"{path} line {lineno}: {field} contains NaN or inf")
    return v


_COLMAP_MODELS = ("PINHOLE", "SIMPLE_PINHOLE", "RADIAL", "SIMPLE_RADIAL")


def read_colmap_cameras(folder):
    """Cameras of a COLMAP text model (PINHOLE, SIMPLE_PINHOLE, RADIAL, SIMPLE_RADIAL) as core
    Cameras, by NAME; radial distortion (k1, k2) goes to ``Camera.extra``.

    Parameters
    ----------
    folder : str
        Holds ``cameras.txt`` and ``images.txt``.

    Returns
    -------
    list of core.camera.Camera
        One per image of ``images.txt``, in file order (pixel centres in ScanLab's convention).

    Raises
    ------
    FileFormatError
        A missing or malformed file; the message names the file, the line and the field.
    """
    intr = {}
    path = os.path.join(folder, "cameras.txt")
    for lineno, ln in enumerate(read_text_lines(path, "COLMAP cameras"), start=1):
        w = ln.split()
        if not w or w[0].startswith("#"):
            continue
        if len(w) < 4:
            raise FileFormatError(f"{path} line {lineno}: expected CAMERA_ID MODEL WIDTH HEIGHT "
                                  "PARAMS...")
        if w[1] == "PINHOLE" and len(w) >= 8:
            fx, fy, cx, cy = _colmap_numbers(w[4:8], float, path, lineno, "fx fy cx cy")
        elif w[1] == "SIMPLE_PINHOLE" and len(w) >= 7:
            fx, cx, cy = _colmap_numbers(w[4:7], float, path, lineno, "f cx cy")
            fy = fx
        elif w[1] == "RADIAL" and len(w) >= 9:
            fx, cx, cy, k1, k2 = _colmap_numbers(w[4:9], float, path, lineno, "f cx cy k1 k2")
            fy = fx
        elif w[1] == "SIMPLE_RADIAL" and len(w) >= 8:
            fx, cx, cy, k1 = _colmap_numbers(w[4:8], float, path, lineno, "f cx cy k")
            fy, k2 = fx, 0.0
        elif w[1] in _COLMAP_MODELS:
            raise FileFormatError(f"{path} line {lineno}: {w[1]} camera lacks its parameters")
        else:
            raise FileFormatError(f"{path} line {lineno}: COLMAP camera model {w[1]} is not "
                                  f"supported ({', '.join(_COLMAP_MODELS)} only)")
        dist = {"k1": float(k1), "k2": float(k2)} if w[1] in ("RADIAL", "SIMPLE_RADIAL") else {}
        size = _colmap_numbers(w[2:4], int, path, lineno, "WIDTH HEIGHT")
        intr[w[0]] = (int(size[0]), int(size[1]),
                      np.array([[fx, 0, cx - 0.5], [0, fy, cy - 0.5], [0, 0, 1]]), dist)
    out = []
    path = os.path.join(folder, "images.txt")
    lines = [(i, ln) for i, ln in enumerate(read_text_lines(path, "COLMAP images"), start=1)
             if not ln.startswith("#")]
    for lineno, ln in lines[::2]:  # every image has a pose line and a points line
        w = ln.split()
        if len(w) < 10:
            continue
        if w[8] not in intr:
            raise FileFormatError(f"{path} line {lineno}: CAMERA_ID {w[8]} is not in "
                                  "cameras.txt")
        width, height, K, dist = intr[w[8]]
        q = _colmap_numbers(w[1:5], float, path, lineno, "QW QX QY QZ")
        t = _colmap_numbers(w[5:8], float, path, lineno, "TX TY TZ")
        if not np.linalg.norm(q) > 0:
            raise FileFormatError(f"{path} line {lineno}: the quaternion is zero")
        try:
            out.append(Camera(w[9], width, height, K, quaternion_to_rotation(q), t,
                              extra=dict(dist)))
        except InputError as err:
            raise FileFormatError(f"{path} line {lineno}: {err}") from None
    return out


def _export_nerfstudio(cap, folder):
    os.makedirs(os.path.join(folder, "images"))
    frames = []
    flip = np.diag([1.0, -1.0, -1.0, 1.0])  # OpenCV camera axes -> OpenGL / Blender camera axes
    for cam in cap.cameras:
        c2w = np.eye(4)
        c2w[:3, :3] = cam.R.T
        c2w[:3, 3] = cam.center
        rel = f"images/{cam.name}.png"
        write_png(os.path.join(folder, rel), _display(_first_image(cap, cam)))
        frames.append({"file_path": rel, "transform_matrix": (c2w @ flip).tolist(),
                       "fl_x": cam.K[0, 0], "fl_y": cam.K[1, 1], "cx": cam.K[0, 2] + 0.5,
                       "cy": cam.K[1, 2] + 0.5, "w": cam.width, "h": cam.height})
    doc = {"camera_model": "OPENCV", "frames": frames}
    atomic_write_bytes(os.path.join(folder, "transforms.json"), json.dumps(doc, indent=1).encode())


def _rectified_pair(cap):
    names = [c.name for c in cap.cameras]
    if len(cap.cameras) < 2:
        raise CaptureError("a Middlebury export needs a stereo pair (two cameras)")
    left, right = (cap.camera("left"), cap.camera("right")) if {"left", "right"} <= set(names) \
        else cap.cameras[:2]
    rel = right.center - left.center
    rel_cam = left.R @ rel
    same_rot = np.abs(left.R - right.R).max() < 1e-6
    same_k = np.abs(left.K[1] - right.K[1]).max() < 1e-6 and abs(left.K[0, 0] - right.K[0, 0]) < 1e-6
    if not (same_rot and same_k and abs(rel_cam[1]) < 1e-6 * np.linalg.norm(rel) and
            abs(rel_cam[2]) < 1e-6 * np.linalg.norm(rel) and rel_cam[0] > 0):
        raise CaptureError("a Middlebury export needs a rectified parallel pair (same rotation and "
                           "intrinsics, right camera along the left camera's +x); this capture's "
                           "pair is converging or general")
    return left, right, float(rel_cam[0])


def _export_middlebury(cap, folder):
    left, right, baseline = _rectified_pair(cap)
    write_png(os.path.join(folder, "im0.png"), _display(_first_image(cap, left)))
    write_png(os.path.join(folder, "im1.png"), _display(_first_image(cap, right)))
    f = left.K[0, 0]
    doffs = right.K[0, 2] - left.K[0, 2]
    ndisp = 64
    if cap.has_ground_truth(left.name, "depth"):
        z = cap.gt(left.name, "depth")
        disp = f * baseline / z - doffs
        write_pfm(os.path.join(folder, "disp0.pfm"), disp)
        ok = np.isfinite(disp)
        if ok.any():
            ndisp = int(np.ceil(disp[ok].max() / 16.0) * 16)
    fmt = lambda K: "[%r 0 %r; 0 %r %r; 0 0 1]" % tuple(float(v) for v in (K[0, 0], K[0, 2], K[1, 1], K[1, 2]))
    calib = (f"cam0={fmt(left.K)}\ncam1={fmt(right.K)}\ndoffs={float(doffs)!r}\n"
             f"baseline={float(baseline) * 1000.0!r}\nwidth={left.width}\nheight={left.height}\n"
             f"ndisp={ndisp}\n")
    atomic_write_bytes(os.path.join(folder, "calib.txt"), calib.encode())


def read_middlebury_calib(path):
    """Parse a Middlebury 2014 ``calib.txt``: returns dict with K0, K1 (3, 3), doffs,
    baseline (millimetres), width, height, ndisp."""
    try:
        text = open(path, encoding="utf-8").read()
    except (OSError, UnicodeDecodeError) as err:
        raise FileFormatError(f"cannot read {path}: {err}") from None
    out = {}
    for ln in text.splitlines():
        if "=" not in ln:
            continue
        k, v = (s.strip() for s in ln.split("=", 1))
        if k in ("cam0", "cam1"):
            nums = re.findall(r"[-+0-9.eE]+", v)
            try:
                K = np.array(nums, dtype=np.float64)
            except ValueError:
                K = np.zeros(0)
            if K.size != 9 or not np.all(np.isfinite(K)):
                raise FileFormatError(f"{path}: {k} must be a 3x3 matrix of numbers "
                                      "[a b c; d e f; g h i]")
            out["K0" if k == "cam0" else "K1"] = K.reshape(3, 3)
        else:
            try:
                out[k] = float(v)
            except ValueError:
                out[k] = v
    for need in ("K0", "K1", "baseline"):
        if need not in out:
            raise FileFormatError(f"{path}: field {need[:-1] if need[0] == 'K' else need} "
                                  "is missing")
    # the numeric fields the importer uses (isint may be anything)
    for key in ("baseline", "doffs", "width", "height", "ndisp", "vmin", "vmax"):
        if key in out and not (isinstance(out[key], float) and np.isfinite(out[key])):
            raise FileFormatError(f"{path}: field {key} must be a number, got {out[key]!r}")
    if not out["baseline"] > 0:
        raise FileFormatError(f"{path}: baseline must be positive (millimetres)")
    return out


def import_capture(folder, out, overwrite=False):
    """Make a capture folder from real photographs.

    ``folder`` is a Middlebury 2014 folder (``im0.png``, ``im1.png``, ``calib.txt``, optional
    ``disp0.pfm``) or a folder with ``calibration.json`` (see the module docstring).
    """
    folder = os.fspath(folder)
    check_output(out, [folder], overwrite, "capture")
    if not os.path.isdir(folder):
        raise CaptureError(f"photo folder {folder} does not exist")
    if os.path.isfile(os.path.join(folder, "calib.txt")):
        return _import_middlebury(folder, out, overwrite)
    if os.path.isfile(os.path.join(folder, "calibration.json")):
        return _import_calibrated(folder, out, overwrite)
    raise CaptureError(f"{folder} has neither calib.txt (Middlebury) nor calibration.json; "
                       "see 'scanlab import-capture --help' for the calibration format")


def middlebury_disparity_range(calib, width):
    """Inclusive integer disparity range a Middlebury ``calib.txt`` states, or None.

    ``vmin`` / ``vmax`` (tight bounds of the true disparities) when present, else
    ``0 .. ndisp - 1`` (``ndisp``: a conservative bound); clipped to the image width.
    """
    def num(key):
        v = calib.get(key)
        return v if isinstance(v, float) and np.isfinite(v) else None
    vmin, vmax, ndisp = num("vmin"), num("vmax"), num("ndisp")
    if vmax is None and ndisp is None:
        return None
    hi = int(np.ceil(vmax)) if vmax is not None else int(ndisp) - 1
    lo = int(np.floor(vmin)) if vmin is not None else 0
    if ndisp is not None:
        hi = min(hi, int(ndisp) - 1)
    hi = min(hi, int(width) - 1)
    lo = max(min(lo, hi), -(int(width) - 1))
    return lo, hi


def _import_middlebury(folder, out, overwrite):
    calib = read_middlebury_calib(os.path.join(folder, "calib.txt"))
    left_img = read_image(safe_join(folder, "im0.png", "im0.png"))
    right_img = read_image(safe_join(folder, "im1.png", "im1.png"))
    if left_img.shape != right_img.shape:
        raise CaptureError(f"{folder}: im0.png and im1.png differ in size")
    h, w = left_img.shape[:2]
    b = calib["baseline"] / 1000.0
    R = np.diag([1.0, -1.0, -1.0])  # a camera at the origin looking down world -Z, Blender-style
    # cam1 = cam0 but for cx (doffs): the pair stays as it is, disparities in its own frame
    left = Camera("left", w, h, calib["K0"], R, np.zeros(3))
    right = Camera("right", w, h, calib["K1"], R, np.array([-b, 0.0, 0.0]))
    rig_params = {"baseline": b, "doffs": float(calib["K1"][0, 2] - calib["K0"][0, 2])}
    rng = middlebury_disparity_range(calib, w)
    if rng is not None:
        rig_params["disparity_range"] = list(rng)
    with CaptureWriter(out, rig="stereo", overwrite=overwrite, image_format="png16",
                       meta={"source": "middlebury", "folder": os.path.abspath(folder)},
                       rig_params=rig_params) as wr:
        wr.add_camera(left)
        wr.add_camera(right)
        wr.add_frame("left", left_img, name="left")
        wr.add_frame("right", right_img, name="right")
        disp_path = os.path.join(folder, "disp0.pfm")
        if os.path.isfile(disp_path):
            disp = read_pfm(disp_path)
            if disp.shape != (h, w):
                raise CaptureError(f"{disp_path} does not match the images' size")
            with np.errstate(divide="ignore", invalid="ignore"):
                z = calib["K0"][0, 0] * b / (disp + calib.get("doffs", 0.0))
            z[~np.isfinite(z) | (z <= 0)] = np.nan
            wr.add_ground_truth("left", depth=z)
    return os.path.abspath(out)


def _import_calibrated(folder, out, overwrite):
    path = os.path.join(folder, "calibration.json")
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise CaptureError(f"{path} is not valid JSON: {err}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("cameras"), list) or not doc["cameras"]:
        raise CaptureError(f"{path}: field 'cameras' must be a non-empty list")
    rig = doc.get("rig", "photos")
    if not isinstance(rig, str):
        raise CaptureError(f"{path}: field 'rig' must be a string")
    with CaptureWriter(out, rig=rig, overwrite=overwrite, image_format="png16",
                       meta={"source": "photos", "folder": os.path.abspath(folder)}) as wr:
        for i, entry in enumerate(doc["cameras"]):
            where = f"{path}: cameras[{i}]"
            if not isinstance(entry, dict) or "image" not in entry:
                raise CaptureError(f"{where} must be an object with an 'image' field")
            img = read_image(safe_join(folder, entry["image"], f"{where}.image"))
            cam = Camera.from_dict({**{k: entry.get(k) for k in ("name", "K", "R", "t")},
                                    "width": img.shape[1], "height": img.shape[0]}, where=where)
            wr.add_camera(cam)
            wr.add_frame(cam.name, img, name=cam.name)
            if entry.get("mask"):
                m = read_image(safe_join(folder, entry["mask"], f"{where}.mask"), gray=True)
                if m.shape != img.shape[:2]:
                    raise CaptureError(f"{where}.mask does not match the image's size")
                wr.add_ground_truth(cam.name, mask=m > 0.5)
        if "bounds_min" in doc and "bounds_max" in doc:
            bounds = [_vector3(doc[k], f"{path}: {k}") for k in ("bounds_min", "bounds_max")]
            name = doc.get("object", "object")
            if not isinstance(name, str):
                raise CaptureError(f"{path}: field 'object' must be the object's name (a string)")
            wr.set_object(name, *bounds)
    return os.path.abspath(out)


def _vector3(value, where):
    if not (isinstance(value, list) and len(value) == 3 and
            all(isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)
                for x in value)):
        raise CaptureError(f"{where} must be a list of 3 numbers (metres), got {value!r}")
    return value


_SEQUENCE_TYPES = (".png", ".jpg", ".jpeg")


def read_image_sequence(folder, focal_px=None, estimate_focal=False):
    """An in-memory ``orbit`` capture of a folder of photographs, for structure from motion.

    The images (PNG or JPEG, sorted by file name, all the same stored size) become the frames,
    one camera per image. No pose is known: the cameras carry placeholder poses (identity) and
    ``meta["true_poses"]`` is False, so the methods leave the reconstruction in its own frame.

    The focal length: ``focal_px`` when given; else, unless ``estimate_focal``, the one the
    JPEG's EXIF states (``FocalLengthIn35mmFilm``, or ``FocalLength`` with the sensor's
    resolution; :func:`core.io.exif.focal_px_from_exif`), refined later by the bundle
    adjustment (``rig_params["focal_source"]``: ``"given"``, ``"exif"`` or ``"estimated"``).
    The pixels stay as stored (one sensor, one set of intrinsics for every image); the EXIF
    orientation of each image is recorded in ``meta["exif_orientation"]`` so that the results
    can be turned upright (:func:`core.io.exif.upright_transform`).

    Parameters
    ----------
    folder : str or path
        Folder holding the images (other files are ignored).
    focal_px : float, optional
        Focal length in pixels; K puts the principal point at the image centre.
    estimate_focal : bool
        Let the method estimate the focal length (the rig's ``known_intrinsics`` false);
        ``focal_px`` is then only the starting guess (default 1.2 times the larger image edge).

    Returns
    -------
    core.capture.Capture
        Gray float32 (H, W) images in [0, 1], one camera per image, named by the file name,
        in file order.
    """
    from .exif import focal_px_from_exif, read_exif
    folder = os.fspath(folder)
    if not os.path.isdir(folder):
        raise CaptureError(f"image folder {folder} does not exist")
    if focal_px is not None and not (np.isfinite(focal_px) and focal_px > 0):
        raise InputError(f"the focal length must be a positive number of pixels, got {focal_px}")
    names = sorted(n for n in os.listdir(folder)
                   if os.path.splitext(n)[1].lower() in _SEQUENCE_TYPES
                   and os.path.isfile(os.path.join(folder, n)))
    if len(names) < 3:
        raise CaptureError(f"{folder} holds {len(names)} PNG/JPEG images; structure from motion "
                           "needs at least 3 frames of one sequence")
    arrays, size, exifs = {}, None, []
    for name in names:                                # loop over files; pixels vectorized
        img = read_image(os.path.join(folder, name), gray=True)
        if size is None:
            size = img.shape
        elif img.shape != size:
            raise CaptureError(f"{os.path.join(folder, name)} is {img.shape[1]}x{img.shape[0]} "
                               f"but {names[0]} is {size[1]}x{size[0]}; all images of a "
                               "sequence must have the same size")
        arrays[name] = img
        exifs.append(read_exif(os.path.join(folder, name)))
    h, w = size
    source = "given" if focal_px is not None and not estimate_focal else "estimated"
    if focal_px is None and not estimate_focal:
        found = [f for f in (focal_px_from_exif(e, w, h) for e in exifs) if f]
        if not found:
            raise InputError("the images carry no EXIF focal length (FocalLengthIn35mmFilm, or "
                             "FocalLength with FocalPlaneXResolution): give it in pixels "
                             "(--focal-px F) or let the method estimate it (--estimate-focal)")
        focal_px, source = float(np.median(found)), "exif"
    start = focal_px if focal_px is not None else 1.2 * max(w, h)
    cams, frames = [], []
    for name in names:
        # the file name is the camera's (and the COLMAP image's) name
        cam = Camera(name, w, h, intrinsics(w, h, start), np.eye(3), np.zeros(3))
        cams.append(cam)
        frames.append({"camera": cam.name, "image": name})
    orient = [int(e.get("orientation", 1)) if isinstance(e.get("orientation"), int) else 1
              for e in exifs]
    return Capture("orbit", cams, frames, arrays=arrays,
                   rig_params={"frames": len(names), "path": "orbit", "orthographic": False,
                               "known_intrinsics": not estimate_focal,
                               "focal_source": source, "photographs": True},
                   meta={"source": "photos", "folder": os.path.abspath(folder),
                         "true_poses": False, "images": names, "exif_orientation": orient,
                         "focal_px_start": float(start)})
