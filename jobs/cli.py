"""The ``scanlab`` command line.

Every command prints progress (a bar with stage and ETA on a terminal, plain lines otherwise),
and every user error prints one line ``scanlab: error: ...`` on stderr and exits non-zero.
"""

import argparse
import json
import os
import sys
import time
import warnings

EXIT_USER_ERROR = 2
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 128 + 13  # as a program killed by SIGPIPE


class UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, no usage dump
        raise UsageError(f"{message} (see '{self.prog} --help')")


class Progress:
    """``progress(fraction, message)`` for the terminal: a bar on a TTY, plain lines otherwise."""

    def __init__(self, stream=None, label=""):
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.monotonic()
        self.label = label
        self.last_line = None
        self.last_fraction = -1.0

    def __call__(self, fraction, message=""):
        elapsed = time.monotonic() - self.start
        eta = ""
        if 0.02 < fraction < 1.0:
            eta = f" ETA {_clock(elapsed * (1 - fraction) / fraction)}"
        if self.tty:
            width = 28
            filled = int(round(fraction * width))
            bar = "#" * filled + "." * (width - filled)
            line = f"\r[{bar}] {fraction * 100:5.1f}% {message[:60]:<60}{eta}"
            self.stream.write(line)
            if fraction >= 1.0:
                self.stream.write("\n")
            self.stream.flush()
        else:
            line = f"{self.label}{fraction * 100:5.1f}% {message}"
            if message != self.last_line or fraction >= self.last_fraction + 0.1 or fraction >= 1:
                self.stream.write(f"[{_clock(elapsed)}] {line}{eta}\n")
                self.stream.flush()
                self.last_line, self.last_fraction = message, fraction

    def note(self, line):
        """Print ``line`` on stdout above the bar (notes before the work: coverage, the rig
        fitted for the method, warnings)."""
        if self.tty:
            self.stream.write("\r\033[K")
            self.stream.flush()
        print(line, flush=True)

    def done(self):
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


def _clock(seconds):
    seconds = int(seconds)
    return f"{seconds // 60}:{seconds % 60:02d}"


def _parse_set(pairs):
    out = {}
    for item in pairs or []:
        if "=" not in item:
            raise UsageError(f"--set {item!r}: expected NAME=VALUE")
        k, v = item.split("=", 1)
        if not k:
            raise UsageError(f"--set {item!r}: the name is empty")
        out[k.strip()] = v.strip()
    return out


def _parser():
    p = _Parser(prog="scanlab", description="ScanLab: virtual capture rigs and classic 3D "
                "reconstruction methods (Blender + numba).")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True

    s = sub.add_parser("methods", help="list the registered methods, rigs and parameters")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.add_argument("--markdown", action="store_true", help="the --set reference as Markdown "
                   "(docs/methods.md is this output)")

    def object_args(s):
        s.add_argument("object", metavar="OBJECT",
                       help="mesh file (.obj .ply .stl .glb .gltf), FILE.blend with --object, or "
                            "a built-in asset name (demo, sphere, cup, suzanne)")
        s.add_argument("--object", dest="object_name", help="object name inside a .blend file")
        s.add_argument("--rig", required=True, help="rig kind (see 'scanlab methods')")
        s.add_argument("--resolution", nargs=2, type=int, metavar=("W", "H"))
        s.add_argument("--samples", type=int, help="Cycles samples per pixel")
        s.add_argument("--force", action="store_true", help="replace an existing output folder")

    def fuse_args(s, views):
        s.add_argument("--fuse", choices=("tsdf", "poisson"), help="merge the views into one "
                       "mesh (DIR/mesh.ply): volumetric fusion or screened Poisson")
        if views:
            s.add_argument("--views", type=int, metavar="N", help="rig positions turned about "
                           "the object, each scanned and fused (default 3 with --fuse on a "
                           "one-sided rig, 1 on turntable / ring / orbit)")
        s.add_argument("--texture", action="store_true", help="UV atlas (xatlas) and a "
                       "texture baked from the captured images: DIR/mesh_texture.png, "
                       "mesh.obj, mesh.mtl")
        s.add_argument("--texture-size", type=int, default=1024, metavar="T",
                       help="texture edge in texels (default 1024)")
        s.add_argument("--fuse-set", action="append", metavar="NAME=VALUE",
                       help="a parameter of the fusion method (repeatable; 'scanlab methods' "
                            "lists them)")

    s = sub.add_parser("scan", help="capture an object with a rig and reconstruct it")
    object_args(s)
    s.add_argument("--method", required=True)
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a method parameter or rig setting (repeatable)")
    s.add_argument("--out", required=True, metavar="DIR")
    fuse_args(s, views=True)

    s = sub.add_parser("capture", help="render a capture folder of an object")
    object_args(s)
    s.add_argument("--set", action="append", metavar="NAME=VALUE", help="a rig setting")
    s.add_argument("--out", required=True, metavar="CAPTURE")

    s = sub.add_parser("reconstruct", help="run a method on a capture folder")
    s.add_argument("capture", metavar="CAPTURE")
    s.add_argument("--method", required=True)
    s.add_argument("--set", action="append", metavar="NAME=VALUE")
    s.add_argument("--out", required=True, metavar="DIR")
    s.add_argument("--force", action="store_true")
    fuse_args(s, views=False)

    s = sub.add_parser("sfm", help="structure from motion on a folder of photographs: "
                       "DIR/sparse/ (COLMAP text model), result.ply, metrics.json",
                       description="IMAGES_DIR holds one image sequence (PNG/JPEG, sorted by "
                       "name, all the same size). The focal length: --focal-px, or the JPEG's "
                       "EXIF (FocalLengthIn35mmFilm, or FocalLength and the sensor resolution; "
                       "refined by the adjustment), or --estimate-focal. Radial distortion "
                       "(k1, k2) is estimated unless --set refine_distortion=false.")
    s.add_argument("images", metavar="IMAGES_DIR")
    s.add_argument("--out", required=True, metavar="DIR")
    focal = s.add_mutually_exclusive_group()
    focal.add_argument("--focal-px", type=float, metavar="F", help="focal length in pixels "
                       "(principal point at the image centre)")
    focal.add_argument("--estimate-focal", action="store_true", help="estimate the focal "
                       "length (start: 1.2 x the larger image edge, or --set focal_px=F)")
    s.add_argument("--method", default="bundle_adjustment",
                   choices=("bundle_adjustment", "factorization"))
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a method parameter (see 'scanlab methods')")
    s.add_argument("--force", action="store_true", help="replace an existing output folder")
    s.add_argument("--blend", action="store_true", help="also write DIR/scene.blend: a camera "
                   "per placed photo with the photo as background image, and the sparse points")

    s = sub.add_parser("stereo", help="disparity of a rectified image pair, as a PFM")
    s.add_argument("left", metavar="LEFT")
    s.add_argument("right", metavar="RIGHT")
    s.add_argument("--method", default="ssd")
    s.add_argument("--max-disp", type=int, required=True)
    s.add_argument("--min-disp", type=int, default=0)
    s.add_argument("--set", action="append", metavar="NAME=VALUE")
    s.add_argument("--out", required=True, metavar="DISP.pfm")
    s.add_argument("--force", action="store_true")

    s = sub.add_parser("evaluate", help="bad-pixel rates of a disparity map against ground truth")
    s.add_argument("disparity", metavar="DISP.pfm")
    s.add_argument("ground_truth", metavar="GT.pfm")
    s.add_argument("--mask", metavar="MASK.png", help="non-occluded mask (255 = evaluated)")
    s.add_argument("--threshold", type=float, default=1.0)
    s.add_argument("--error-image", metavar="PNG", help="where to write the error image")
    s.add_argument("--force", action="store_true", help="replace an existing error image")

    s = sub.add_parser("align", help="ICP: align SOURCE.ply to TARGET.ply; prints the 4x4 "
                       "transform and the RMSE")
    s.add_argument("source", metavar="SOURCE.ply")
    s.add_argument("target", metavar="TARGET.ply")
    s.add_argument("--out", required=True, metavar="ALIGNED.ply")
    s.add_argument("--method", default="point_to_plane", choices=("point_to_plane", "point_to_point"))
    s.add_argument("--trim", type=float, default=0.9, help="fraction of closest pairs kept")
    s.add_argument("--max-distance", type=float, help="reject pairs farther apart (metres)")
    s.add_argument("--coarse", action="store_true",
                   help="also search for the pose from features (FPFH + RANSAC): for clouds "
                   "with no rough initial alignment")
    s.add_argument("--force", action="store_true")

    s = sub.add_parser("merge", help="many scans of unknown pose into one mesh: coarse "
                       "registration, ICP of every overlapping pair, global relaxation, "
                       "volumetric merge; MESH.merge.json holds the poses and residuals")
    s.add_argument("scans", nargs="+", metavar="SCAN",
                   help="PLY point clouds (with normals) or ScanLab result folders")
    s.add_argument("--out", required=True, metavar="MESH.ply",
                   help="the merged mesh, in the first scan's frame")
    s.add_argument("--method", default="tsdf", choices=("tsdf", "poisson"))
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a merge parameter (repeatable; 'scanlab methods' lists them)")
    s.add_argument("--force", action="store_true")

    s = sub.add_parser("mesh", help="a watertight mesh from oriented points (Poisson or TSDF)")
    s.add_argument("points", metavar="POINTS.ply")
    s.add_argument("--method", default="poisson", choices=("poisson", "tsdf"))
    s.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="a parameter of the method (repeatable; 'scanlab methods' lists them)")
    s.add_argument("--out", required=True, metavar="MESH.ply")
    s.add_argument("--force", action="store_true")

    s = sub.add_parser("export", help="a capture as a COLMAP model, nerfstudio transforms.json "
                       "or Middlebury stereo folder")
    s.add_argument("capture", metavar="CAPTURE")
    s.add_argument("--format", required=True, choices=("colmap", "nerfstudio", "middlebury"))
    s.add_argument("--out", required=True, metavar="DIR")
    s.add_argument("--force", action="store_true")

    s = sub.add_parser("import-capture", help="a capture folder from real photographs: a "
                       "Middlebury folder (im0/im1/calib.txt) or images + calibration.json",
                       description="FOLDER holds a Middlebury 2014 pair (im0.png, im1.png, "
                       "calib.txt, optional disp0.pfm) or images with a calibration.json: "
                       '{"rig": KIND, "cameras": [{"name", "image", "K", "R", "t", "mask"?}], '
                       '"bounds_min"?, "bounds_max"?} with x_cam = R X + t (OpenCV axes).')
    s.add_argument("folder", metavar="FOLDER")
    s.add_argument("--out", required=True, metavar="CAPTURE")
    s.add_argument("--force", action="store_true")

    s = sub.add_parser("demo", help="the main job on the built-in demo scene, with an HTML report")
    s.add_argument("--out", default="out/demo", metavar="DIR")
    s.add_argument("--force", action="store_true", help="replace an existing demo folder")
    s.add_argument("--quick", action="store_true", help="fewer methods, smaller renders")

    s = sub.add_parser("batch", help="run a plan of objects x rigs x methods on Dask; writes "
                       "DIR/<object>/<rig>/<method>/, DIR/summary.csv and DIR/summary.html")
    s.add_argument("plan", metavar="PLAN.toml", help="[[objects]] path or name, [[rigs]] kind "
                   "and settings, [[methods]] name and grid (see scanlab/jobs/batch/__init__.py)")
    s.add_argument("--out", required=True, metavar="DIR", help="output folder (on a cluster: "
                   "a folder every worker sees at the same path)")
    s.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler "
                   "(tcp://host:8786); default: a LocalCluster on this machine")
    s.add_argument("--workers", type=int, metavar="N", help="LocalCluster worker processes "
                   "(default: one per core; 0: no Dask, one task after another)")
    s.add_argument("--force", action="store_true", help="replace outputs that exist from other "
                   "inputs (up-to-date outputs are skipped anyway)")
    s.add_argument("--max-runs", type=int, metavar="N", help="most runs the plan may expand to "
                   "(default 1000)")
    s.add_argument("--allow-absolute-paths", action="store_true", help="object paths and globs "
                   "may lead outside the plan's folder")
    return p


def _cmd_methods(args):
    from ..core import registry
    if args.json:
        print(json.dumps(registry.to_json(), indent=1))
        return 0
    if args.markdown:
        print(methods_markdown(), end="")
        return 0
    print("Methods (use with --method; parameters with --set NAME=VALUE):")
    for m in sorted(registry.methods(), key=lambda m: (m.family, m.name)):
        print(f"  {m.name:<18} {m.family:<12} rigs: {', '.join(m.rigs):<24} -> {m.result}")
        print(f"      {m.summary}")
        for prm in m.params:
            rng = ""
            if prm.choices:
                rng = f" one of {'|'.join(prm.choices)}"
            elif prm.min is not None or prm.max is not None:
                rng = f" in [{prm.min}, {prm.max}]"
            print(f"      --set {prm.name}={prm.default!s:<8} {prm.type.__name__}{rng}: {prm.help}")
    print("\nRigs (use with --rig; settings with --set NAME=VALUE):")
    for kind, r in registry.rigs().items():
        print(f"  {kind:<18} {r['summary']}")
        for prm in r["params"]:
            print(f"      --set {prm.name}={prm.default!s:<8} {prm.type.__name__}: {prm.help}")
    print("\nFusion (use with --fuse, parameters with --fuse-set NAME=VALUE; scanlab mesh "
          "--method, parameters with --set):")
    for st in registry.steps("fusion"):
        print(f"  {st.name:<18} {st.summary}")
        scan = dict(st.job_defaults)
        for prm in st.params:
            extra = f" (scans: {scan[prm.name]})" if prm.name in scan else ""
            print(f"      --fuse-set {prm.name}={prm.default!s:<8} {prm.type.__name__}: "
                  f"{prm.help}{extra}")
    print("\nMerge (scanlab merge, parameters with --set NAME=VALUE):")
    for st in registry.steps("registration"):
        print(f"  {st.name:<18} {st.summary}")
        for prm in st.params:
            print(f"      --set {prm.name}={prm.default!s:<8} {prm.type.__name__}: {prm.help}")
    return 0


def _param_rows(params):
    rows = ["| `--set` | type | default | range | meaning |", "|---|---|---|---|---|"]
    for p in params:
        rng = "|".join(p.choices) if p.choices else \
            (f"{p.min} .. {p.max}" if p.min is not None or p.max is not None else "")
        rows.append(f"| `{p.name}` | {p.type.__name__} | `{p.default}` | {rng} | "
                    f"{p.help.replace('|', '/')} |")
    return rows


def methods_markdown():
    """The ``--set`` reference of every rig and method, generated from the registry."""
    from ..core import registry
    out = ["# ScanLab methods and rigs", "",
           "Generated by `scanlab methods --markdown` from the registry; a test keeps it current.",
           "", "## Rigs", ""]
    for kind, r in registry.rigs().items():
        out += [f"### `{kind}`", "", r["summary"], ""] + _param_rows(r["params"]) + [""]
    out += ["## Methods", ""]
    for m in sorted(registry.methods(), key=lambda m: (m.family, m.name)):
        out += [f"### `{m.name}` ({m.family}; rigs: {', '.join(m.rigs)}; result: {m.result})", "",
                m.summary, ""] + _param_rows(m.params) + [""]
    out += ["## Fusion", "", "`--fuse NAME` with `--fuse-set NAME=VALUE` (scan, reconstruct, the "
            "operator's Fuse and Fusion parameters), `scanlab mesh --method NAME` with `--set`.",
            ""]
    for st in registry.steps("fusion"):
        scan = ", ".join(f"`{k}={v}`" for k, v in st.job_defaults)
        out += [f"### `{st.name}`", "", st.summary + (f"; scans and reconstructions use {scan}"
                                                      if scan else ""), ""] + \
            _param_rows(st.params) + [""]
    for st in registry.steps("registration"):
        out += [f"## `scanlab {st.name}`", "", st.summary, ""] + _param_rows(st.params) + [""]
    return "\n".join(out)


def _cmd_scan(args, progress):
    from . import api
    summary = api.scan(args.object, rig=args.rig, method=args.method, out=args.out,
                       object_name=args.object_name, overrides=_parse_set(args.set),
                       resolution=args.resolution, samples=args.samples, overwrite=args.force,
                       progress=progress, notes=getattr(progress, "note", print),
                       **_fuse_options(args))
    _print_summary(summary)
    return 0


def _cmd_capture(args, progress):
    from . import api
    path = api.capture(args.object, rig=args.rig, out=args.out, object_name=args.object_name,
                       resolution=args.resolution, samples=args.samples,
                       settings=_parse_set(args.set), overwrite=args.force, progress=progress,
                       notes=getattr(progress, "note", print))
    print(f"capture written to {path}")
    return 0


def _cmd_reconstruct(args, progress):
    from . import api
    summary = api.reconstruct(args.capture, method=args.method, out=args.out,
                              params=_parse_set(args.set), overwrite=args.force,
                              progress=progress, **_fuse_options(args))
    _print_summary(summary)
    return 0


def _cmd_sfm(args, progress):
    from . import api
    summary = api.sfm(args.images, args.out, method=args.method, focal_px=args.focal_px,
                      estimate_focal=args.estimate_focal, params=_parse_set(args.set),
                      overwrite=args.force, progress=progress, blend=args.blend)
    _print_summary(summary)
    cm = summary["metrics"].get("cameras", {})
    if "frames_placed" in cm:
        parts = [f"{cm['frames_placed']} of {summary['frames']} images placed",
                 f"{cm.get('points', '?')} points"]
        if "reprojection_error_mean_px" in cm:
            parts.append(f"reprojection error {cm['reprojection_error_mean_px']:.3g} px mean per "
                         f"observation (COLMAP's figure), RMS {cm['reprojection_error_rms_px']:.3g}"
                         f" px, median {cm['reprojection_error_median_px']:.3g} px")
        print("  " + ", ".join(parts))
        if cm.get("outlier_observations"):
            print(f"  {cm['outlier_observations']} observations off by more than "
                  f"{cm['outlier_threshold_px']:.3g} px rejected as outliers "
                  f"({cm['outlier_points']} points dropped with them)")
        if "focal_px" in cm:
            src = cm.get("focal_source", "")
            how = {"estimated": "estimated", "exif": "refined from the EXIF value",
                   "refined": "refined from the given value", "given": "given"}.get(src, src)
            start = cm.get("focal_px_start")
            print(f"  focal length {cm['focal_px']:.1f} px" + (f" ({how}" if how else "") +
                  (f"; start {start:.1f} px)" if how not in ("", "given") and start and
                   src in ("estimated", "exif", "refined") else (")" if how else "")))
        for miss in cm.get("images_not_placed", []):
            print(f"  not placed: {miss['image']}: {miss['reason']}")
    return 0


def _fuse_options(args):
    opts = {"fuse": args.fuse, "texture": args.texture, "texture_size": args.texture_size,
            "fuse_params": _parse_set(args.fuse_set)}
    if getattr(args, "views", None) is not None:
        opts["views"] = args.views
    return opts


def _print_summary(summary):
    m = summary["metrics"]
    print(f"{m['method']} on rig {m['rig']}: wrote {', '.join(summary['files'])} to {summary['out']}")
    surf = m.get("surface")
    if surf:
        print(f"  accuracy (90 % of points within): {surf['accuracy']:.4g} m = "
              f"{surf['accuracy_rel'] * 100:.2f} % of the diagonal; completeness at 1 %: "
              f"{surf['completeness'] * 100:.1f} %")
    print("  timings: " + ", ".join(f"{k} {v:.2f}" for k, v in m["timings"].items()))
    trust = m.get("trust") or {}
    if trust.get("reasons"):
        print("  untrustworthy: " + "; ".join(trust["reasons"]))
    fused = m.get("fused")
    if fused:
        what = f"{fused['method']} fusion of {fused['views']} view(s)" if fused["method"] \
            else "mesh"
        print(f"  {what}: {fused['vertices']} vertices, {fused['faces']} faces, "
              f"{'watertight' if fused['watertight'] else str(fused['holes']) + ' hole(s)'}")
        fs = fused.get("surface")
        if fs:
            print(f"    accuracy {fs['accuracy_rel'] * 100:.2f} % of the diagonal, completeness "
                  f"at 1 %: {fs['completeness'] * 100:.1f} %")
        tx = fused.get("texture")
        if tx:
            psnr = tx.get("psnr_db_mean")
            print(f"    texture {tx['size']}x{tx['size']}, {tx['coverage'] * 100:.1f} % of texels "
                  f"seen" + (f", re-rendered PSNR {psnr:.1f} dB" if psnr is not None else ""))


def _cmd_stereo(args, progress):
    from . import api
    from ..core.io.images import read_image
    from ..core.io.pfm import write_pfm
    _refuse_existing(args.out, args.force, [args.left, args.right], "disparity file")
    params = _parse_set(args.set)
    for name in params:  # they would collide with stereo()'s own arguments (a TypeError)
        if name in ("max_disparity", "min_disparity"):
            raise UsageError(f"--set {name}: give the disparity range with "
                             f"--{name[:3]}-disp, not --set")
        if name in ("method", "left", "right", "progress", "cancelled"):
            raise UsageError(f"--set {name}: not a parameter of method {args.method}")
    left, right = read_image(args.left), read_image(args.right)
    t0 = time.perf_counter()
    disp = api.stereo(left, right, method=args.method, max_disparity=args.max_disp,
                      min_disparity=args.min_disp, progress=progress, **params)
    write_pfm(args.out, disp)
    valid = float((disp == disp).mean())
    print(f"{args.method}: {disp.shape[1]}x{disp.shape[0]} disparity in "
          f"{time.perf_counter() - t0:.2f} s, {valid * 100:.1f} % of pixels with an estimate, "
          f"written to {args.out}")
    return 0


def _cmd_evaluate(args, progress):
    import numpy as np
    from ..core.errors import FileFormatError
    from ..core.io.images import read_image, write_png
    from ..core.io.pfm import read_pfm
    if not 0 < args.threshold < float("inf"):
        raise UsageError(f"--threshold {args.threshold:g}: the bad-pixel threshold must be a "
                         "positive number of pixels")
    out = args.error_image if args.error_image is not None else \
        os.path.splitext(args.disparity)[0] + "_error.png"  # "" is refused, not the default
    _refuse_existing(out, args.force, [args.disparity, args.ground_truth, args.mask],
                     "error image")
    disp, gt = read_pfm(args.disparity), read_pfm(args.ground_truth)
    if disp.shape != gt.shape:
        raise FileFormatError(f"{args.disparity} is {disp.shape[1]}x{disp.shape[0]} but "
                              f"{args.ground_truth} is {gt.shape[1]}x{gt.shape[0]}")
    known = np.isfinite(gt)
    masks = {"all": known}
    if args.mask:
        m = read_image(args.mask)
        if m.shape[:2] != gt.shape:
            raise FileFormatError(f"mask {args.mask} does not match the ground truth's size")
        masks["nonocc"] = known & ((m if m.ndim == 2 else m[..., 0]) > 0.5)
    err = np.abs(disp - gt)
    bad = ~(err <= args.threshold)  # NaN (no estimate) counts as bad
    print(f"threshold {args.threshold:g} px")
    for name, m in masks.items():
        have = m & np.isfinite(disp)
        mean = float(err[have].mean()) if have.any() else float("nan")
        print(f"  {name:<7} bad {bad[m].mean() * 100:6.2f} %   mean abs error {mean:.3f} px   "
              f"({int(m.sum())} pixels, {have.sum() / max(1, m.sum()) * 100:.1f} % with an estimate)")
    img = np.zeros(gt.shape + (3,), np.float32)
    e = np.clip(np.nan_to_num(err, nan=args.threshold * 4) / (args.threshold * 4), 0, 1)
    img[..., 0] = np.where(known, e, 0)
    img[..., 1] = np.where(known & ~bad, 1 - e, 0)
    write_png(out, img)
    print(f"  error image: {out} (green good, red bad, black unknown)")
    return 0


def _refuse_existing(path, force, inputs, what="output file"):
    """An output file that exists only with --force, and never an input or a folder."""
    from ..core.io.atomic import check_output
    check_output(path, inputs, force, what, file=True)


def _cmd_align(args, progress):
    import numpy as np
    from ..core.surface import align_files
    _refuse_existing(args.out, args.force, [args.source, args.target], "aligned copy")
    T, rmse = align_files(args.source, args.target, args.out, method=args.method,
                          trim=args.trim, max_distance=args.max_distance, coarse=args.coarse)
    print(np.array2string(np.asarray(T), precision=6, suppress_small=True))
    print(f"rmse: {rmse:.6g} m")
    print(f"aligned copy of {args.source} written to {args.out}")
    return 0


def _cmd_merge(args, progress):
    from .api import merge
    done = merge(args.scans, args.out, args.method, _parse_set(args.set), overwrite=args.force,
                 progress=progress)
    mesh, body, report_path = done["mesh"], done["report"], done["report_path"]
    for note in body["notes"]:
        print(f"note: {note}")
    for p in body["pairs"]:
        if p["used"]:
            print(f"pair {p['scans'][0]} - {p['scans'][1]}: overlap {p['overlap']:.2f}, "
                  f"rmse {p['rmse_m']:.3g} m, residual {p['residual_before_m']:.3g} -> "
                  f"{p['residual_after_m']:.3g} m")
    lb, la = body["loop_closure_before"], body["loop_closure_after"]
    print(f"loop closure: {lb['rms_m']:.3g} m rms before relaxation, {la['rms_m']:.3g} m after")
    for name in body["unmatched"]:
        print(f"warning: {name} overlaps no scan connected to {body['frame']}; left out "
              "(move it roughly into place, or try --set min_overlap=0.1)")
    print(f"{args.method}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces written to "
          f"{args.out} ({body['frame']}'s frame); report {report_path}")
    return 0


def _cmd_mesh(args, progress):
    from ..core import registry
    from ..core.errors import InputError, RegistryError
    from ..core.surface import mesh_file
    _refuse_existing(args.out, args.force, [args.points], "mesh file")
    step = registry.step(args.method)
    known = {p.name: p for p in step.params}
    params = {}
    for k, v in _parse_set(args.set).items():
        if k not in known:
            raise InputError(f"--set {k}: mesh --method {args.method} takes {', '.join(known)}")
        try:
            params[k] = known[k].coerce(v, f"mesh --method {args.method}")
        except RegistryError as err:
            raise InputError(str(err)) from None
    mesh = mesh_file(args.points, args.method, args.out, **params)
    print(f"{args.method}: {len(mesh.vertices)} vertices, {len(mesh.faces)} faces written to "
          f"{args.out}")
    return 0


def _cmd_export(args, progress):
    from ..core.io.exchange import export_capture
    path = export_capture(args.capture, args.format, args.out, overwrite=args.force)
    print(f"{args.format} export written to {path}")
    return 0


def _cmd_import_capture(args, progress):
    from ..core.io.exchange import import_capture
    path = import_capture(args.folder, args.out, overwrite=args.force)
    print(f"capture written to {path}")
    return 0


def _cmd_demo(args, progress):
    from .demo import run_demo
    report = run_demo(args.out, overwrite=args.force, quick=args.quick, progress=progress)
    print(f"demo report: {report}")
    return 0


def _cmd_batch(args, progress):
    from .batch import run_plan
    rows = run_plan(args.plan, args.out, scheduler=args.scheduler, workers=args.workers,
                    force=args.force, progress=progress, max_runs=args.max_runs,
                    allow_absolute=args.allow_absolute_paths)
    counts = {s: sum(r["status"] == s for r in rows) for s in ("done", "cached", "failed")}
    print(f"batch: {len(rows)} runs: {counts['done']} done, {counts['cached']} up to date, "
          f"{counts['failed']} failed; {os.path.join(args.out, 'summary.csv')}, "
          f"{os.path.join(args.out, 'summary.html')}")
    for r in rows:
        if r["status"] == "failed":
            print(f"  failed {r['object']}/{r['rig']}/{r['run']}: {r['error']}")
    return 1 if counts["failed"] else 0


def main(argv=None):
    """Entry point of the ``scanlab`` command; returns the exit code."""
    from ..core.signals import interrupting_signals
    from ..core.errors import ScanLabError
    try:
        args = _parser().parse_args(argv)
    except UsageError as err:
        print(f"scanlab: error: {err}", file=sys.stderr)
        return EXIT_USER_ERROR
    # Blender's per-render log lines would break the progress bar (addon/capture.py)
    os.environ.setdefault("SCANLAB_RENDER_LOG", "0")
    progress = Progress(label=f"{args.command}: ")
    handler = {"methods": lambda a, p: _cmd_methods(a), "scan": _cmd_scan,
               "capture": _cmd_capture, "reconstruct": _cmd_reconstruct,
               "stereo": _cmd_stereo, "evaluate": _cmd_evaluate, "demo": _cmd_demo, "batch": _cmd_batch,
               "export": _cmd_export, "align": _cmd_align, "merge": _cmd_merge, "mesh": _cmd_mesh, "import-capture": _cmd_import_capture,
               "sfm": _cmd_sfm}[args.command]
    # SIGTERM and SIGHUP end a run as Ctrl-C does: the same clean-up, nothing partial left
    with interrupting_signals() as received, warnings.catch_warnings():
        warnings.showwarning = _show_warning
        try:
            code = handler(args, progress)
            sys.stdout.flush()  # a closed pipe shows here, not at exit
            return code
        except (ScanLabError, UsageError) as err:
            progress.done() if progress.tty and progress.last_line else None
            print(f"scanlab: error: {err}", file=sys.stderr)
            return EXIT_USER_ERROR
        except BrokenPipeError:  # `scanlab methods | head -1`: the reader has what it wanted
            _silence_stdout()
            return EXIT_BROKEN_PIPE
        except OSError as err:  # full or read-only disk, a file where a folder should be ...
            from ..core.io.atomic import describe_os_error
            print(f"scanlab: error: {describe_os_error(err)}", file=sys.stderr)
            return EXIT_USER_ERROR
        except KeyboardInterrupt:
            from ..core.signals import defer_sigint
            name = f" ({received[-1].name})" if received else ""
            try:
                with defer_sigint():  # a second Ctrl-C while saying so: no traceback
                    print(f"scanlab: interrupted; no partial output was left{name}",
                          file=sys.stderr)
            except (OSError, KeyboardInterrupt):  # the terminal is gone (SIGHUP)
                pass
            return 128 + (int(received[-1]) if received else 2)


def _show_warning(message, category, filename, lineno, file=None, line=None,
                  _default=warnings.showwarning):
    """Degraded input (:class:`ScanLabWarning`) as one line ``scanlab: warning: ...``."""
    from ..core.errors import ScanLabWarning
    if issubclass(category, ScanLabWarning):
        print(f"scanlab: warning: {message}", file=sys.stderr)
    else:
        _default(message, category, filename, lineno, file, line)


def _silence_stdout():
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


if __name__ == "__main__":
    sys.exit(main())
