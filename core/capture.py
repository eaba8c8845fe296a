"""The capture folder: ``capture.json`` + images + ground truth.

``capture.json`` (version 1)::

    {
      "version": 1,
      "rig": "stereo",                      # rig kind
      "units": "m",
      "cameras": [{"name", "width", "height", "K", "R", "t", "model"}, ...],   # x_cam = R X + t
      "lights": [{"name", "type", "position", "direction", "strength", ...}, ...],
      "projector": null | {"name", "width", "height", "K", "R", "t", ...},
      "frames": [{"camera": "left", "image": "images/left.exr", ...}, ...],
      "ground_truth": {"left": {"depth": "...pfm", "normals": "...exr", "mask": "...png"}},
      "object": {"name", "bounds_min", "bounds_max", "surface": "ground_truth/surface.ply"},
      "rig_params": {...},                  # the rig's own settings (baseline, angles, ...)
      "meta": {...}                         # source, renderer, samples, timings
    }

Frames may carry more keys (``light``, ``pattern``, ``step``, ``angle``) that the methods of
their rig read. Every path is relative and stays inside the folder. Writing goes through a
temporary folder renamed at the end (:class:`CaptureWriter`), so an interrupted capture leaves
nothing, and an existing capture is only replaced when asked.
"""

import json
import os

import numpy as np

from .camera import Camera
from .errors import CaptureError, InputError, ScanLabError
from .io.atomic import atomic_folder, safe_join
from .io.images import read_image, write_exr, write_png
from .io.pfm import read_pfm, write_pfm
from .io.ply import read_ply, write_ply

CAPTURE_VERSION = 1
CAPTURE_FILE = "capture.json"
_MAX_JSON_BYTES = 64 * 1024 * 1024
_MAX_NPY_ITEMS = 1 << 30  # a ground-truth array: (H, W, 3) of a 2^28-pixel image at most


class Capture:
    """A loaded (or in-memory) capture.

    Attributes
    ----------
    root : str or None
        The capture folder (None for a capture built in memory).
    rig : str
    cameras : list of Camera
    lights, frames : list of dict
    projector : dict or None
    ground_truth : dict of camera name -> dict of kind -> relative path
    object : dict
    rig_params, meta : dict
    """

    def __init__(self, rig, cameras, frames, lights=None, projector=None, ground_truth=None,
                 object=None, rig_params=None, meta=None, root=None, units="m",
                 arrays=None):
        self.rig = rig
        self.cameras = list(cameras)
        self.frames = list(frames)
        self.lights = list(lights or [])
        self.projector = projector
        self.ground_truth = dict(ground_truth or {})
        self.object = dict(object or {})
        self.rig_params = dict(rig_params or {})
        self.meta = dict(meta or {})
        self.root = root
        self.units = units
        self._arrays = dict(arrays or {})  # relative path -> array, for in-memory captures
        self._cache = {}

    # --- access ---------------------------------------------------------------------------
    def camera(self, name=None):
        """The camera called ``name`` (default: the first, the reference camera)."""
        if name is None:
            if not self.cameras:
                raise CaptureError("the capture has no cameras")
            return self.cameras[0]
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise CaptureError(f"the capture has no camera {name!r} (it has "
                           f"{', '.join(c.name for c in self.cameras) or 'none'})")

    def frames_of(self, camera=None, **match):
        """Indices of frames of ``camera`` whose keys equal ``match``."""
        out = []
        for i, fr in enumerate(self.frames):
            if camera is not None and fr.get("camera") != camera:
                continue
            if all(fr.get(k) == v for k, v in match.items()):
                out.append(i)
        return out

    def image(self, frame, gray=False):
        """(H, W) or (H, W, 3) float32 image of frame index ``frame`` (cached)."""
        if not 0 <= frame < len(self.frames):
            raise CaptureError(f"frame {frame} does not exist (the capture has {len(self.frames)})")
        fr = self.frames[frame]
        img = self._load(fr["image"], f"frames[{frame}].image", read_image)
        cam = self.camera(fr["camera"])
        if img.shape[:2] != (cam.height, cam.width):
            raise CaptureError(f"frames[{frame}].image {fr['image']} is {img.shape[1]}x"
                               f"{img.shape[0]} but camera {cam.name!r} is "
                               f"{cam.width}x{cam.height}")
        if gray and img.ndim == 3:
            from .io.images import to_gray
            img = to_gray(img)
        return img

    def images(self, camera=None, gray=False, **match):
        """List of images of the frames :meth:`frames_of` selects."""
        return [self.image(i, gray=gray) for i in self.frames_of(camera, **match)]

    def has_ground_truth(self, camera, kind):
        return kind in self.ground_truth.get(camera, {})

    def gt(self, camera, kind):
        """Ground truth of ``camera``: ``depth`` (H, W) float32 metres (NaN = background),
        ``normals`` (H, W, 3) world unit vectors, or ``mask`` (H, W) bool object mask."""
        entry = self.ground_truth.get(camera, {})
        if kind not in entry:
            raise CaptureError(f"the capture has no ground-truth {kind} for camera {camera!r}")
        where = f"ground_truth.{camera}.{kind}"
        if kind == "depth":
            d = self._load(entry[kind], where, _read_float)
            d = d.astype(np.float32)
            d[~np.isfinite(d) | (d <= 0)] = np.nan
            return d
        if kind == "mask":
            return self._load(entry[kind], where, read_image) > 0.5
        return self._load(entry[kind], where, _read_float)

    def _surface(self):
        """The true surface samples: a dict with ``points`` and possibly ``normals``."""
        rel = self.object.get("surface")
        if not rel:
            return None
        if rel in self._arrays:  # in memory: the points, normals under "<rel>#normals"
            return {"points": self._arrays[rel], "normals": self._arrays.get(rel + "#normals")}
        return self._load(rel, "object.surface", read_ply)

    def surface_points(self):
        """(N, 3) points sampled on the true surface (``object.surface``), or None."""
        surface = self._surface()
        return None if surface is None else surface["points"]

    def surface_normals(self):
        """(N, 3) unit normals of :meth:`surface_points`, or None when the capture has none."""
        surface = self._surface()
        if surface is None or surface.get("normals") is None:
            return None
        normals = np.asarray(surface["normals"], np.float64)
        if normals.shape != np.shape(surface["points"]):
            raise CaptureError(f"object.surface: {len(normals)} normals for "
                               f"{len(surface['points'])} points")
        return normals

    @property
    def bounds(self):
        """((3,), (3,)) the object's axis-aligned bounds in world coordinates, or None."""
        if "bounds_min" in self.object and "bounds_max" in self.object:
            return (np.asarray(self.object["bounds_min"], float),
                    np.asarray(self.object["bounds_max"], float))
        return None

    @property
    def diagonal(self):
        """Length of the object's bounding-box diagonal (metres), or None."""
        b = self.bounds
        return None if b is None else float(np.linalg.norm(b[1] - b[0]))

    def _load(self, rel, where, reader):
        if rel in self._cache:
            return self._cache[rel]
        if rel in self._arrays:
            value = self._arrays[rel]
        else:
            if self.root is None:
                raise CaptureError(f"{where}: {rel!r} is not in this in-memory capture")
            full = safe_join(self.root, rel, where)
            if not os.path.isfile(full):
                raise CaptureError(f"{where}: file {rel} is missing from {self.root}")
            try:
                value = reader(full)
            except ScanLabError as err:
                raise CaptureError(f"{where}: {err}") from None
        self._cache[rel] = value
        return value

    # --- serialisation --------------------------------------------------------------------
    def to_json(self):
        return {
            "version": CAPTURE_VERSION, "rig": self.rig, "units": self.units,
            "cameras": [c.to_dict() for c in self.cameras],
            "lights": self.lights, "projector": self.projector, "frames": self.frames,
            "ground_truth": self.ground_truth, "object": self.object,
            "rig_params": self.rig_params, "meta": self.meta,
        }

    @classmethod
    def load(cls, folder):
        """Load and validate a capture folder; a malformed one raises :class:`CaptureError`."""
        folder = os.fspath(folder)
        path = os.path.join(folder, CAPTURE_FILE)
        if not os.path.isdir(folder):
            raise CaptureError(f"capture folder {folder} does not exist")
        if not os.path.isfile(path):
            raise CaptureError(f"{folder} is not a capture folder: it has no {CAPTURE_FILE}")
        if os.path.getsize(path) > _MAX_JSON_BYTES:
            raise CaptureError(f"{path} is larger than {_MAX_JSON_BYTES >> 20} MB")
        try:
            with open(path, "rb") as f:
                doc = json.loads(f.read().decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as err:
            raise CaptureError(f"{path} is not valid JSON: {err}") from None
        return cls.from_json(doc, root=folder, where=path)

    @classmethod
    def from_json(cls, doc, root=None, where=CAPTURE_FILE):
        if not isinstance(doc, dict):
            raise CaptureError(f"{where}: the top level must be an object")
        version = doc.get("version")
        if not isinstance(version, int) or isinstance(version, bool):
            raise CaptureError(f"{where}: field 'version' must be an integer "
                               f"(this ScanLab writes {CAPTURE_VERSION})")
        if version > CAPTURE_VERSION:
            raise CaptureError(f"{where}: capture format version {version} is newer than this "
                               f"ScanLab understands ({CAPTURE_VERSION}); update ScanLab")
        if version < 1:
            raise CaptureError(f"{where}: field 'version' must be >= 1, got {version}")
        rig = doc.get("rig")
        if not isinstance(rig, str) or not rig:
            raise CaptureError(f"{where}: field 'rig' must be a non-empty string")
        cams = doc.get("cameras")
        if not isinstance(cams, list) or not cams:
            raise CaptureError(f"{where}: field 'cameras' must be a non-empty list")
        cameras = []
        for i, c in enumerate(cams):
            try:
                cameras.append(Camera.from_dict(c, where=f"cameras[{i}]"))
            except InputError as err:
                raise CaptureError(f"{where}: {err}") from None
        names = [c.name for c in cameras]
        if len(set(names)) != len(names):
            raise CaptureError(f"{where}: camera names must be unique, got {names}")
        frames = doc.get("frames", [])
        if not isinstance(frames, list):
            raise CaptureError(f"{where}: field 'frames' must be a list")
        for i, fr in enumerate(frames):
            if not isinstance(fr, dict):
                raise CaptureError(f"{where}: frames[{i}] must be an object")
            if fr.get("camera") not in names:
                raise CaptureError(f"{where}: frames[{i}].camera {fr.get('camera')!r} is not one "
                                   f"of the cameras {names}")
            if root is not None:
                safe_join(root, fr.get("image"), f"{where}: frames[{i}].image")
            elif not isinstance(fr.get("image"), str):
                raise CaptureError(f"{where}: frames[{i}].image must be a path string")
        gt = doc.get("ground_truth", {}) or {}
        if not isinstance(gt, dict):
            raise CaptureError(f"{where}: field 'ground_truth' must be an object")
        for cam, entry in gt.items():
            if cam not in names:
                raise CaptureError(f"{where}: ground_truth.{cam} names no camera")
            if not isinstance(entry, dict):
                raise CaptureError(f"{where}: ground_truth.{cam} must be an object")
            for kind, rel in entry.items():
                if kind not in ("depth", "normals", "mask", "position"):
                    raise CaptureError(f"{where}: ground_truth.{cam}.{kind} is not one of "
                                       "depth, normals, mask, position")
                if root is not None:
                    safe_join(root, rel, f"{where}: ground_truth.{cam}.{kind}")
        for key, kind in (("lights", list), ("object", dict), ("rig_params", dict),
                          ("meta", dict)):
            if key in doc and doc[key] is not None and not isinstance(doc[key], kind):
                raise CaptureError(f"{where}: field {key!r} must be a{'n object' if kind is dict else ' list'}")
        _check_lights(doc.get("lights") or [], where)
        obj = doc.get("object") or {}
        for key in ("bounds_min", "bounds_max"):
            if key in obj:
                b = obj[key]
                if not (isinstance(b, list) and len(b) == 3 and all(_is_number(x) for x in b)):
                    raise CaptureError(f"{where}: object.{key} must be a list of 3 finite "
                                       f"numbers, got {b!r:.80}")
        if "bounds_min" in obj and "bounds_max" in obj and \
                any(lo > hi for lo, hi in zip(obj["bounds_min"], obj["bounds_max"])):
            raise CaptureError(f"{where}: object.bounds_min {obj['bounds_min']} exceeds "
                               f"bounds_max {obj['bounds_max']}")
        if "surface" in obj and root is not None:
            safe_join(root, obj["surface"], f"{where}: object.surface")
        projector = doc.get("projector")
        if projector is not None and not isinstance(projector, dict):
            raise CaptureError(f"{where}: field 'projector' must be an object or null")
        return cls(rig, cameras, frames, lights=doc.get("lights") or [], projector=projector,
                   ground_truth=gt, object=obj, rig_params=doc.get("rig_params") or {},
                   meta=doc.get("meta") or {}, root=root, units=doc.get("units", "m"))


def _is_number(x):
    return isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)


def _check_lights(lights, where):
    """The light fields methods read (shadow lamp, Helmholtz positions, photometric suns)."""
    for i, light in enumerate(lights):
        w = f"{where}: lights[{i}]"
        if not isinstance(light, dict):
            raise CaptureError(f"{w} must be an object (name, type, position, direction, "
                               "strength)")
        name = light.get("name", f"light_{i}")
        if not isinstance(name, str) or not name:
            raise CaptureError(f"{w}.name must be a non-empty string, got {name!r}")
        if "type" in light and not isinstance(light["type"], str):
            raise CaptureError(f"{w}.type must be a string such as 'sun' or 'point'")
        for key in ("position", "direction"):
            v = light.get(key)
            if key in light and not (isinstance(v, list) and len(v) == 3 and
                                      all(_is_number(x) for x in v)):
                raise CaptureError(f"{w}.{key} must be a list of 3 finite numbers, got {v!r}")
        if light.get("strength") is not None and not _is_number(light["strength"]):
            raise CaptureError(f"{w}.strength must be a finite number, got "
                               f"{light['strength']!r}")


def _read_float(path):
    if path.lower().endswith(".pfm"):
        return read_pfm(path)
    if path.lower().endswith(".npy"):
        try:
            # mapped first: a header declaring a huge shape fails against the file's size
            # instead of allocating it
            mapped = np.load(path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as err:
            raise CaptureError(f"{path} is not a readable .npy array: {err}") from None
        if mapped.size > _MAX_NPY_ITEMS:
            raise CaptureError(f"{path}: a .npy array of shape {mapped.shape} is too large "
                               f"(more than {_MAX_NPY_ITEMS} values)")
        return np.array(mapped)
    return read_image(path)


class CaptureWriter:
    """Build a capture folder atomically.

    Use as a context manager; the folder appears only when the block finishes without error::

        with CaptureWriter(out, rig="stereo") as w:
            w.add_camera(cam)
            w.add_frame("left", image)
            w.add_ground_truth("left", depth=d, normals=n, mask=m)
            w.set_object("Suzanne", lo, hi, surface_points=pts)

    Parameters
    ----------
    folder : str
        The capture folder to create.
    rig : str
        Rig kind recorded in ``capture.json``.
    overwrite : bool
        Replace an existing folder (otherwise an existing folder is an error, checked up front).
    image_format : str
        ``"exr"`` (float, linear) or ``"png16"``.
    """

    def __init__(self, folder, rig, overwrite=False, image_format="exr", rig_params=None,
                 meta=None):
        self.folder = os.path.abspath(os.fspath(folder))
        if os.path.exists(self.folder) and not overwrite:
            raise ScanLabError(f"capture {self.folder} already exists; choose another folder or "
                               "pass --force (overwrite=True) to replace it")
        if image_format not in ("exr", "png16"):
            raise InputError(f"image_format must be 'exr' or 'png16', got {image_format!r}")
        self.rig = rig
        self.overwrite = overwrite
        self.image_format = image_format
        self.cameras, self.frames, self.lights = [], [], []
        self.projector = None
        self.ground_truth, self.object = {}, {}
        self.rig_params = dict(rig_params or {})
        self.meta = dict(meta or {})
        self._ctx = None
        self.tmp = None

    def __enter__(self):
        self._ctx = atomic_folder(self.folder, overwrite=self.overwrite, what="capture")
        self.tmp = self._ctx.__enter__()
        try:
            os.makedirs(os.path.join(self.tmp, "images"))
            os.makedirs(os.path.join(self.tmp, "ground_truth"))
        except BaseException as err:  # a full disk: no partial folder, one OutputError
            self._ctx.__exit__(type(err), err, err.__traceback__)
            raise
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            try:
                self._write_json()
            except BaseException as err:
                self._ctx.__exit__(type(err), err, err.__traceback__)
                raise
        return self._ctx.__exit__(exc_type, exc, tb)

    def add_camera(self, camera):
        if any(c.name == camera.name for c in self.cameras):
            raise InputError(f"camera {camera.name!r} added twice")
        self.cameras.append(camera)

    def add_frame(self, camera, image, name=None, **keys):
        """Write one image; ``keys`` (light, pattern, step...) are stored with the frame.

        Returns the frame index."""
        idx = len(self.frames)
        stem = name or f"{idx:04d}_{camera}"
        ext = "exr" if self.image_format == "exr" else "png"
        rel = f"images/{stem}.{ext}"
        path = os.path.join(self.tmp, rel)
        img = np.asarray(image, dtype=np.float32)
        if self.image_format == "exr":
            write_exr(path, img)
        else:
            write_png(path, img, bits=16)
        self.frames.append({"camera": camera, "image": rel, **keys})
        return idx

    def add_ground_truth(self, camera, depth=None, normals=None, mask=None):
        """Write ground truth of one camera: depth (H, W) metres, NaN background; normals
        (H, W, 3) world; mask (H, W) bool."""
        entry = self.ground_truth.setdefault(camera, {})
        if depth is not None:
            rel = f"ground_truth/{camera}_depth.pfm"
            write_pfm(os.path.join(self.tmp, rel), depth)
            entry["depth"] = rel
        if normals is not None:
            rel = f"ground_truth/{camera}_normals.exr"
            write_exr(os.path.join(self.tmp, rel), normals)
            entry["normals"] = rel
        if mask is not None:
            rel = f"ground_truth/{camera}_mask.png"
            write_png(os.path.join(self.tmp, rel), np.asarray(mask, dtype=np.float32))
            entry["mask"] = rel

    def set_object(self, name, bounds_min, bounds_max, surface_points=None,
                   surface_normals=None, **extra):
        """Record the scanned object: bounds (world, metres) and optional true surface samples
        (with their unit normals, which make the accuracy figures exact below the samples'
        spacing)."""
        self.object = {"name": name, "bounds_min": [float(x) for x in bounds_min],
                       "bounds_max": [float(x) for x in bounds_max], **extra}
        if surface_points is not None:
            rel = "ground_truth/surface.ply"
            write_ply(os.path.join(self.tmp, rel), surface_points, normals=surface_normals)
            self.object["surface"] = rel

    def _write_json(self):
        cap = Capture(self.rig, self.cameras, self.frames, lights=self.lights,
                      projector=self.projector, ground_truth=self.ground_truth,
                      object=self.object, rig_params=self.rig_params, meta=self.meta)
        doc = cap.to_json()
        Capture.from_json(json.loads(json.dumps(doc)), root=self.tmp)  # validate what we write
        with open(os.path.join(self.tmp, CAPTURE_FILE), "w", encoding="utf-8") as f:
            json.dump(doc, f, indent=1)
