"""Build the self-contained extension zips: ScanLab plus the wheels of its dependencies.

Blender brings its own Python and numpy, but not numba, OpenCV, scikit-image, xatlas or scipy.
This copies the extension's files to ``build/extension``, downloads the wheels of the
dependencies for every platform and every Python of the supported Blender versions (3.11 for
4.5 LTS, 3.13 for 5.2 LTS and 5.3), lists them in a copy of the manifest (``platforms``,
``wheels``, as Blender's extension guidelines ask) and builds one zip per platform with
Blender's own ``blender_ext.py --split-platforms``. Run it through ``make extension-wheels``::

    python tools/extension_wheels.py --blender-ext PATH [--platform linux-x64 ...] [--out dist]

The packages ScanLab imports are pinned to the versions installed here (what the tests ran);
pip resolves what they need for each Python against the numpy that Blender ships (checked, not
bundled). A pure-Python wheel gets one version for every Python, because Blender keeps only the
newest wheel of a name among those that fit.
"""

import argparse
import importlib.metadata as metadata
import os
import pathlib
import re
import shutil
import subprocess
import sys
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: What the extension imports at run time besides Blender's own numpy.
RUNTIME_ROOTS = ("numba", "opencv-python-headless", "scikit-image", "xatlas", "scipy")

#: Provided by Blender itself; bundling a second copy would shadow it.
PROVIDED_BY_BLENDER = {"numpy"}

#: Python of the supported Blender versions -> the numpy that Blender has (what the bpy wheels
#: 4.5.18 and 5.2.4 / 5.3.1 require), to resolve the dependencies against.
BLENDER_PYTHONS = {"3.11": "numpy==1.26.4", "3.13": "numpy>=2.2,<3"}

#: Blender platform name -> pip platform tags (pip takes any of them).
PLATFORMS = {
    "linux-x64": ["manylinux2014_x86_64", "manylinux_2_17_x86_64", "manylinux_2_27_x86_64",
                  "manylinux_2_28_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_11_0_arm64", "macosx_12_0_arm64", "macosx_14_0_arm64"],
}


def _key(name):
    return re.sub(r"[-_.]+", "-", name).lower()


def root_versions(roots=RUNTIME_ROOTS):
    """{distribution: installed version} of the packages the extension imports."""
    return {_key(name): metadata.version(name) for name in roots}


def wheel_name_version(filename):
    """("scikit-image", "0.26.0") of a wheel file name."""
    name, version = filename.split("-")[:2]
    return _key(name), version


def is_pure(filename):
    return filename.endswith("-none-any.whl")


def download(requirements, platform, python, dest, constraints=()):
    """Wheels of ``requirements`` and what they need for one platform and Python (pip's
    resolver); returns their file names."""
    dest.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        cfile = pathlib.Path(tmp) / "constraints.txt"
        cfile.write_text("".join(f"{c}\n" for c in constraints))
        cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--only-binary=:all:",
               "--implementation", "cp", "--python-version", python, "--dest", tmp,
               "-c", str(cfile)]
        for tag in PLATFORMS[platform]:
            cmd += ["--platform", tag]
        subprocess.run(cmd + list(requirements), check=True)
        names = sorted(p.name for p in pathlib.Path(tmp).glob("*.whl"))
        for name in names:
            if not (dest / name).exists():
                shutil.move(os.path.join(tmp, name), dest / name)
    return names


def collect_wheels(platforms, pythons, dest, versions=None):
    """Download every wheel the zips need into ``dest``.

    Returns
    -------
    bundled : list of str
        Wheel file names to list in the manifest (numpy left out).
    resolved : dict of (platform, python) -> {distribution: version}
    """
    versions = versions or root_versions()
    pins = [f"{name}=={version}" for name, version in versions.items()]
    pure = {}  # one version per pure-Python wheel across every platform and Python
    bundled, resolved = set(), {}
    for python in sorted(pythons):  # the oldest Python first: its pure wheels fit the newer
        numpy = BLENDER_PYTHONS[python]
        for platform in platforms:
            names = download(pins + [numpy], platform, python, dest,
                             constraints=[f"{n}=={v}" for n, v in sorted(pure.items())])
            got = {}
            for name in names:
                dist, version = wheel_name_version(name)
                got[dist] = version
                if dist in PROVIDED_BY_BLENDER:
                    continue
                if is_pure(name):
                    pure.setdefault(dist, version)
                bundled.add(name)
            resolved[platform, python] = got
    for name in bundled:  # a stray download of another version would confuse Blender's pick
        dist, version = wheel_name_version(name)
        assert not is_pure(name) or pure[dist] == version, name
    for path in dest.glob("*.whl"):
        if path.name not in bundled:
            path.unlink()
    return sorted(bundled), resolved


def copy_sources(dest):
    """The files git tracks or would track (not ignored), without tests, benchmarks, tools."""
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"],
                           cwd=ROOT, check=True, capture_output=True, text=True).stdout.split()
    skip = ("tests/", "bench/", "tools/", ".ci/", "docs/")
    if dest.exists():
        shutil.rmtree(dest)
    for rel in files:
        if rel.startswith(skip) or not (ROOT / rel).is_file():
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, target)


def write_manifest(dest, wheel_names, platforms):
    """Add ``platforms`` and ``wheels`` to the copy of the manifest in ``dest``."""
    if isinstance(platforms, str):
        platforms = [platforms]
    text = (dest / "blender_manifest.toml").read_text()
    listing = "".join(f'  "./wheels/{name}",\n' for name in wheel_names)
    quoted = ", ".join(f'"{p}"' for p in platforms)
    extra = f'\nplatforms = [{quoted}]\n\nwheels = [\n{listing}]\n'
    # top-level keys must come before the first [table]
    head, sep, tail = text.partition("\n[")
    (dest / "blender_manifest.toml").write_text(head.rstrip() + "\n" + extra + sep + tail)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--platform", nargs="+", default=sorted(PLATFORMS), choices=sorted(PLATFORMS))
    p.add_argument("--python", nargs="+", default=sorted(BLENDER_PYTHONS),
                   choices=sorted(BLENDER_PYTHONS))
    p.add_argument("--out", default=str(ROOT / "dist"))
    p.add_argument("--blender-ext", required=True, help="path of Blender's blender_ext.py")
    args = p.parse_args(argv)
    staging = ROOT / "build" / "extension"
    copy_sources(staging)
    # downloads are kept beside the staging copy, so a rebuild only fetches what changed
    cache = ROOT / "build" / "wheels"
    names, resolved = collect_wheels(args.platform, args.python, cache)
    (staging / "wheels").mkdir()
    for name in names:
        shutil.copy2(cache / name, staging / "wheels" / name)
    write_manifest(staging, names, args.platform)
    # Blender's own check of the manifest, the wheel list and the platforms
    subprocess.run([sys.executable, args.blender_ext, "validate", str(staging)], check=True)
    os.makedirs(args.out, exist_ok=True)
    subprocess.run([sys.executable, args.blender_ext, "build", "--source-dir", str(staging),
                    "--output-dir", args.out, "--split-platforms"], check=True)
    for (platform, python), got in sorted(resolved.items()):
        print(f"{platform} Python {python}: " + ", ".join(
            f"{k} {v}" for k, v in sorted(got.items()) if k not in PROVIDED_BY_BLENDER))
    return 0


if __name__ == "__main__":
    sys.exit(main())
