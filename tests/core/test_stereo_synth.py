"""Synthetic stereo captures for the stereo tests: a textured tilted plane seen by two cameras
(parallel or toed-in), with exact ground-truth depth. Not a test module itself."""

import numpy as np

from scanlab.core.camera import Camera, intrinsics, look_at
from scanlab.core.capture import Capture

NORMAL = np.array([0.25, -1.0, 0.15])
NORMAL = NORMAL / np.linalg.norm(NORMAL)
_AX1 = np.cross(NORMAL, [0.0, 0.0, 1.0])
_AX1 /= np.linalg.norm(_AX1)
_AX2 = np.cross(NORMAL, _AX1)


def texture(a, b, seed=3):
    """Band-limited random texture of plane coordinates (metres), values in [0, 1]."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(a)
    for _ in range(40):
        f = rng.uniform(8, 40)          # cycles per metre
        th = rng.uniform(0, np.pi)
        ph = rng.uniform(0, 2 * np.pi)
        out += np.cos(2 * np.pi * f * (np.cos(th) * a + np.sin(th) * b) + ph)
    return (0.5 + 0.5 * out / np.abs(out).max()).astype(np.float32)


def render(cam):
    """(H, W) image and (H, W) camera-z depth of the plane through the origin."""
    o, d = cam.pixel_rays()
    s = -(o @ NORMAL) / (d @ NORMAL)
    p = o + s[:, None] * d
    img = texture(p @ _AX1, p @ _AX2).reshape(cam.height, cam.width)
    return img, s.reshape(cam.height, cam.width).astype(np.float32)


def capture(toe_in_deg=0.0, baseline=0.3, distance=3.0, width=160, height=120, focal=200.0,
            yaw_right_deg=0.0):
    """A stereo Capture (in memory) of the plane, with ground-truth depth and mask."""
    K = intrinsics(width, height, focal)
    cams = []
    for name, sx in (("left", -0.5), ("right", 0.5)):
        eye = np.array([sx * baseline, -distance, 0.0])
        if toe_in_deg > 0:
            target = np.array([0.0, 0.0, 0.0])
        else:
            target = eye + np.array([0.0, distance, 0.0])
        R, t = look_at(eye, target)
        if toe_in_deg > 0:
            # rotate about the camera y axis by the toe-in angle: look_at already converges on
            # the origin; scale the convergence to the asked angle
            ang = np.deg2rad(toe_in_deg) * (1 if sx < 0 else -1)
            base_ang = np.arctan2(abs(sx) * baseline, distance) * (1 if sx < 0 else -1)
            extra = ang - base_ang
            c, s_ = np.cos(extra), np.sin(extra)
            Ry = np.array([[c, 0, -s_], [0, 1, 0], [s_, 0, c]])
            R = Ry @ R
            t = -R @ eye
        if name == "right" and yaw_right_deg:
            a = np.deg2rad(yaw_right_deg)
            Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            R = Rz @ R
            t = -R @ eye
        cams.append(Camera(name, width, height, K, R, t))
    arrays = {}
    frames = []
    for cam in cams:
        img, depth = render(cam)
        arrays[f"images/{cam.name}.exr"] = img
        frames.append({"camera": cam.name, "image": f"images/{cam.name}.exr"})
        if cam.name == "left":
            arrays["ground_truth/left_depth.pfm"] = depth
            arrays["ground_truth/left_mask.png"] = np.isfinite(depth)
    gt = {"left": {"depth": "ground_truth/left_depth.pfm", "mask": "ground_truth/left_mask.png"}}
    obj = {"name": "plane", "bounds_min": [-1.2, -0.6, -1.0], "bounds_max": [1.2, 0.6, 1.0]}
    return Capture("stereo", cams, frames, ground_truth=gt, object=obj, arrays=arrays)


def test_synthetic_capture_is_consistent():
    """The synthetic pair itself: a left pixel's true 3-D point has the same texture value
    where it projects in the right image (so the stereo tests measure the methods)."""
    cap = capture(toe_in_deg=4.0)
    camL, camR = cap.camera("left"), cap.camera("right")
    depth = cap.gt("left", "depth")
    pts = camL.backproject(depth).reshape(-1, 3)
    uv, _ = camR.project(pts)
    inside = (uv[:, 0] > 1) & (uv[:, 0] < camR.width - 2) & (uv[:, 1] > 1) & \
        (uv[:, 1] < camR.height - 2)
    o, d = camR.pixel_rays(uv[inside])
    s = -(o @ NORMAL) / (d @ NORMAL)
    p = o + s[:, None] * d
    np.testing.assert_allclose(texture(p @ _AX1, p @ _AX2),
                               cap.image(0).reshape(-1)[inside], atol=1e-5)
