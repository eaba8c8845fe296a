"""Structure from motion on real photographs: ScanLab's ``scanlab sfm`` and COLMAP (pycolmap).

Both run on the same files in one run: ``../shared/data/real-monstree/images`` (23 phone photos
of a tree sculpture, iPhone 7, 1008x756 with their EXIF; AliceVision's ``dataset_monstree``,
see that folder's README for its terms), or the folders named in ``SCANLAB_SFM_REAL`` (paths
separated by ``:``). ScanLab runs at its defaults for photographs (focal length from EXIF,
refined, radial distortion k1 k2); COLMAP at pycolmap's defaults (SIFT extraction with one
shared camera, exhaustive matching, incremental mapping; its focal prior also from EXIF).

Printed side by side: images placed, 3D points, observations, mean reprojection error per
observation (COLMAP's measure) and ScanLab's RMS beside it, the focal length, the pose
difference of the common images after the best similarity (ScanLab onto COLMAP: rotation in
degrees, camera centres in % of the spread of COLMAP's centres), and wall time.
"""

import os
import pathlib
import shutil
import tempfile
import time

os.environ.setdefault("NUMBA_CACHE_DIR", os.path.join(os.path.dirname(__file__), "..", ".cache",
                                                      "numba"))

import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
DEFAULT = HERE.parent.parent / "shared" / "data" / "real-monstree" / "images"


def _folders():
    env = os.environ.get("SCANLAB_SFM_REAL")
    paths = [pathlib.Path(p) for p in env.split(":")] if env else [DEFAULT]
    return [p for p in paths if p.is_dir()]


def run_scanlab(images, out):
    """ScanLab at its defaults for photographs; returns (summary dict, {name: (R, t)}, s)."""
    from scanlab.core.io.exchange import read_colmap_cameras
    from scanlab.jobs import api
    t0 = time.perf_counter()
    summary = api.sfm(str(images), str(out), overwrite=True)
    seconds = time.perf_counter() - t0
    cams = read_colmap_cameras(os.path.join(out, "sparse"))
    return summary["metrics"]["cameras"], {c.name: (c.R, c.t) for c in cams}, seconds


def _cam_from_world(image):
    cfw = image.cam_from_world
    return cfw() if callable(cfw) else cfw


def run_colmap(images, work):
    """pycolmap's defaults: extract, match exhaustively, map; the largest model."""
    import pycolmap
    db = work / "database.db"
    t0 = time.perf_counter()
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE)
    pycolmap.match_exhaustive(db)
    recs = pycolmap.incremental_mapping(db, images, work)
    seconds = time.perf_counter() - t0
    if not recs:
        return None, {}, seconds
    rec = max(recs.values(), key=lambda r: r.num_reg_images())
    poses = {}
    for img in rec.images.values():                     # loop over images
        cfw = _cam_from_world(img)
        poses[img.name] = (np.asarray(cfw.rotation.matrix()), np.asarray(cfw.translation))
    cam = next(iter(rec.cameras.values()))
    stats = {"frames_placed": rec.num_reg_images(), "points": rec.num_points3D(),
             "observations": int(sum(len(p.track.elements) for p in rec.points3D.values())),
             "reprojection_error_mean_px": float(rec.compute_mean_reprojection_error()),
             "focal_px": float(cam.params[0]), "model": str(cam.model).split(".")[-1]}
    return stats, poses, seconds


def pose_difference(ours, theirs):
    """Rotation (deg) and centre (% of the spread of their centres) differences of the images
    both placed, after the similarity that best maps ours onto theirs."""
    from scanlab.core.sfm.geometry import pose_errors, similarity_to_truth
    common = sorted(set(ours) & set(theirs))
    if len(common) < 3:
        return None
    Ra = np.array([ours[n][0] for n in common])
    ta = np.array([ours[n][1] for n in common])
    Rb = np.array([theirs[n][0] for n in common])
    tb = np.array([theirs[n][1] for n in common])
    sim = similarity_to_truth(Ra, ta, Rb, tb)
    rot, cerr = pose_errors(Ra, ta, Rb, tb, sim)
    centres = -np.einsum("fji,fj->fi", Rb, tb)
    spread = float(np.max(np.linalg.norm(centres[:, None] - centres[None], axis=2)))
    return {"images": len(common), "rot_mean": float(rot.mean()), "rot_max": float(rot.max()),
            "centre_mean_pct": float(cerr.mean() / spread * 100),
            "centre_max_pct": float(cerr.max() / spread * 100)}


def main():
    folders = _folders()
    if not folders:
        print(f"no photographs found (looked in {DEFAULT}; set SCANLAB_SFM_REAL)")
        return
    try:
        import pycolmap
    except ImportError:
        print("pycolmap is not installed: pip install -r bench/requirements.txt")
        return
    for images in folders:
        n = len([p for p in images.iterdir() if p.suffix.lower() in (".jpg", ".jpeg", ".png")])
        print(f"\n{images} ({n} images); COLMAP {pycolmap.__version__}")
        work = pathlib.Path(tempfile.mkdtemp(prefix="bench_sfm_real_"))
        try:
            ours, our_poses, t_ours = run_scanlab(images, work / "scanlab")
            (work / "colmap").mkdir()
            theirs, their_poses, t_theirs = run_colmap(images, work / "colmap")
        finally:
            shutil.rmtree(work, ignore_errors=True)
        if theirs is None:
            print("COLMAP made no model")
            continue
        rows = [("images placed", f"{ours['frames_placed']} of {n}",
                 f"{theirs['frames_placed']} of {n}"),
                ("3D points", ours["points"], theirs["points"]),
                ("observations", ours["observations"], theirs["observations"]),
                ("reprojection error, mean per observation (px)",
                 f"{ours['reprojection_error_mean_px']:.3f}",
                 f"{theirs['reprojection_error_mean_px']:.3f}"),
                ("reprojection error, RMS (px)", f"{ours['reprojection_error_rms_px']:.3f}", "-"),
                ("focal length (px)", f"{ours['focal_px']:.1f} (k1 {ours['k1']:.3f}, "
                 f"k2 {ours['k2']:.3f})", f"{theirs['focal_px']:.1f} ({theirs['model']})"),
                ("wall time (s)", f"{t_ours:.1f}", f"{t_theirs:.1f}")]
        w = max(len(r[0]) for r in rows)
        print(f"{'':<{w}}  {'ScanLab':>28}  {'COLMAP':>28}")
        for name, a, b in rows:
            print(f"{name:<{w}}  {str(a):>28}  {str(b):>28}")
        diff = pose_difference(our_poses, their_poses)
        if diff:
            print(f"poses of the {diff['images']} images both placed, after a similarity fit: "
                  f"rotation {diff['rot_mean']:.2f} deg mean / {diff['rot_max']:.2f} max, "
                  f"centres {diff['centre_mean_pct']:.2f} % mean / {diff['centre_max_pct']:.2f} %"
                  " max of COLMAP's camera spread")
        for miss in ours.get("images_not_placed", []):
            print(f"ScanLab did not place {miss['image']}: {miss['reason']}")


if __name__ == "__main__":
    main()
