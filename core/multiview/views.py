"""The views of a capture packed for the volumetric kernels: cameras, images, silhouettes.

One view per camera (its first frame). Silhouettes come from the capture's ground-truth object
masks, from a ``mask`` image named in each frame (real photographs with hand-made masks), or
from a threshold on the difference to the background colour (estimated from the image border).
"""

from dataclasses import dataclass

import numpy as np

from ..errors import CaptureError, InputError
from ..io.images import read_image

#: Silhouette sources a method may ask for.
SILHOUETTE_SOURCES = ("auto", "mask", "frame", "background")


@dataclass
class Views:
    """Cameras, images and silhouettes as stacked arrays.

    Attributes
    ----------
    names : list of str
    R : (n, 3, 3) float64
        World-to-camera rotations.
    t : (n, 3) float64
        World-to-camera translations (metres).
    intr : (n, 5) float64
        (fx, skew, cx, fy, cy) in pixels.
    ortho : (n,) uint8
        1 for orthographic cameras (fx, fy in pixels per metre).
    size : (n, 2) int32
        (width, height) of each view; the stacks are padded to the largest.
    centers : (n, 3) float64
        Camera centres (world, metres).
    images : (n, H, W, 3) float32 or None
        Linear colour images (grey images are repeated into 3 channels).
    masks : (n, H, W) uint8
        Silhouettes (1 = object).
    """

    names: list
    R: np.ndarray
    t: np.ndarray
    intr: np.ndarray
    ortho: np.ndarray
    size: np.ndarray
    centers: np.ndarray
    images: np.ndarray
    masks: np.ndarray

    @property
    def n(self):
        return len(self.names)

    def cams(self):
        """The camera arrays in kernel order: R, t, intr, ortho, size."""
        return self.R, self.t, self.intr, self.ortho, self.size


def pack_cameras(cameras):
    """Stack :class:`core.camera.Camera` objects into kernel arrays (R, t, intr, ortho, size)."""
    R = np.stack([c.R for c in cameras]).astype(np.float64)
    t = np.stack([c.t for c in cameras]).astype(np.float64)
    intr = np.array([[c.K[0, 0], c.K[0, 1], c.K[0, 2], c.K[1, 1], c.K[1, 2]] for c in cameras],
                    np.float64)
    ortho = np.array([c.model == "orthographic" for c in cameras], np.uint8)
    size = np.array([[c.width, c.height] for c in cameras], np.int32)
    return R, t, intr, ortho, size


def background_silhouette(image, threshold=0.1):
    """Silhouette of an object in front of a plain background.

    Parameters
    ----------
    image : (H, W, 3) or (H, W) float32
        Linear image.
    threshold : float
        A pixel is object when its largest channel difference to the background colour (the
        median of the image border) exceeds this value (linear radiance units).

    Returns
    -------
    (H, W) uint8
    """
    img = np.asarray(image, np.float32)
    if img.ndim == 2:
        img = img[:, :, None]
    border = np.concatenate([img[0], img[-1], img[:, 0], img[:, -1]])
    bg = np.median(border, axis=0)
    return (np.abs(img - bg).max(axis=2) > threshold).astype(np.uint8)


def load_views(capture, silhouette="auto", background_threshold=0.1, need_images=True,
               min_views=2, method="method"):
    """Pack the views of ``capture`` for the volumetric kernels.

    Parameters
    ----------
    capture : core.capture.Capture
    silhouette : {"auto", "mask", "frame", "background"}
        Where the silhouettes come from: the ground-truth object masks, a ``mask`` image path
        in each frame, or a threshold against the background; ``auto`` takes the first that
        every view has.
    background_threshold : float
        Threshold of :func:`background_silhouette`.
    need_images : bool
        Load the colour images too.
    min_views : int
        Fewer views than this is an error.
    method : str
        Name for messages.

    Returns
    -------
    Views
    """
    if silhouette not in SILHOUETTE_SOURCES:
        raise InputError(f"{method}: silhouette source {silhouette!r} is not one of "
                         f"{', '.join(SILHOUETTE_SOURCES)}")
    cams, frames = [], []
    for cam in capture.cameras:
        idx = capture.frames_of(cam.name)
        if idx:
            cams.append(cam)
            frames.append(idx[0])
    if len(cams) < min_views:
        raise InputError(f"{method} needs at least {min_views} views of the object from "
                         f"different directions; the capture has {len(cams)} camera(s) with "
                         "an image. Capture with the turntable or ring rig (views >= 2)")
    source = silhouette
    if source == "auto":
        if all(capture.has_ground_truth(c.name, "mask") for c in cams):
            source = "mask"
        elif all("mask" in capture.frames[f] for f in frames):
            source = "frame"
        else:
            source = "background"
    h = max(c.height for c in cams)
    w = max(c.width for c in cams)
    masks = np.zeros((len(cams), h, w), np.uint8)
    images = np.zeros((len(cams), h, w, 3), np.float32) if need_images else None
    for k, (cam, f) in enumerate(zip(cams, frames)):
        img = None
        if need_images or source == "background":
            img = capture.image(f)
            if img.ndim == 2:
                img = np.repeat(img[:, :, None], 3, axis=2)
            if need_images:
                images[k, :cam.height, :cam.width] = img[:, :, :3]
        if source == "mask":
            if not capture.has_ground_truth(cam.name, "mask"):
                raise CaptureError(f"{method}: camera {cam.name!r} has no object mask in the "
                                   "capture; use silhouette=background for photographs on a "
                                   "plain background, or add a mask per frame")
            m = np.asarray(capture.gt(cam.name, "mask"))
        elif source == "frame":
            rel = capture.frames[f].get("mask")
            if not rel:
                raise CaptureError(f"{method}: frame {f} of camera {cam.name!r} names no "
                                   "'mask' image; use silhouette=background or mask")
            m = capture._load(rel, f"frames[{f}].mask", read_image) > 0.5
        else:
            m = background_silhouette(img, background_threshold)
        m = np.asarray(m)
        if m.ndim == 3:
            m = m[:, :, 0]
        if m.shape != (cam.height, cam.width):
            raise CaptureError(f"{method}: the silhouette of camera {cam.name!r} is "
                               f"{m.shape[1]}x{m.shape[0]} but the camera is "
                               f"{cam.width}x{cam.height}")
        if not m.any():
            hint = (f"; raise or lower background_threshold (now {background_threshold})"
                    if source == "background" else "; check that the object is in view")
            raise InputError(f"{method}: the silhouette of camera {cam.name!r} is empty "
                             f"(source: {source}){hint}")
        masks[k, :cam.height, :cam.width] = m.astype(np.uint8)
    R, t, intr, ortho, size = pack_cameras(cams)
    centers = np.stack([c.center for c in cams])
    return Views([c.name for c in cams], R, t, intr, ortho, size, centers, images, masks)
