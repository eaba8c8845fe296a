"""Build a self-contained extension zip: ScanLab plus the wheels of its dependencies.

Blender brings its own Python and numpy, but not numba, OpenCV, scikit-image, xatlas or scipy.
This copies the extension's files to ``build/extension``, downloads the wheels of the
dependencies for one platform (the versions installed in this environment, so the zip runs
what the tests ran), lists them in a copy of the manifest and builds the zip with Blender's
own ``blender_ext.py``. Run it through ``make extension-wheels``::

    python tools/extension_wheels.py [--platform linux-x64|windows-x64|macos-arm64] [--out dist]
"""

import argparse
import importlib.metadata as metadata
import os
import pathlib
import re
import shutil
import subprocess
import sys

from packaging.requirements import Requirement

ROOT = pathlib.Path(__file__).resolve().parents[1]

#: What the extension imports at run time besides Blender's own numpy.
RUNTIME_ROOTS = ("numba", "opencv-python-headless", "scikit-image", "xatlas", "scipy")

#: Provided by Blender itself; bundling a second copy would shadow it.
PROVIDED_BY_BLENDER = {"numpy"}

#: Blender platform name -> pip platform tags (newest first is not needed: pip takes any).
PLATFORMS = {
    "linux-x64": ["manylinux2014_x86_64", "manylinux_2_17_x86_64", "manylinux_2_27_x86_64",
                  "manylinux_2_28_x86_64"],
    "windows-x64": ["win_amd64"],
    "macos-arm64": ["macosx_11_0_arm64", "macosx_12_0_arm64", "macosx_14_0_arm64"],
}


def _key(name):
    return re.sub(r"[-_.]+", "-", name).lower()


def runtime_closure(roots=RUNTIME_ROOTS):
    """{distribution: installed version} of ``roots`` and everything they require here."""
    seen, stack = {}, list(roots)
    while stack:
        name = stack.pop()
        if _key(name) in seen or _key(name) in PROVIDED_BY_BLENDER:
            continue
        dist = metadata.distribution(name)
        seen[_key(name)] = dist.version
        for text in dist.requires or []:
            req = Requirement(text)
            if req.marker is None or req.marker.evaluate({"extra": ""}):
                stack.append(req.name)
    return dict(sorted(seen.items()))


def copy_sources(dest):
    """The files git tracks or would track (not ignored), without tests, benchmarks, tools."""
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT, check=True, capture_output=True,
                           text=True).stdout.split()
    skip = ("tests/", "bench/", "tools/", ".ci/", "docs/")
    if dest.exists():
        shutil.rmtree(dest)
    for rel in files:
        if rel.startswith(skip):
            continue
        target = dest / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(ROOT / rel, target)


def download_wheels(versions, platform, dest):
    wheels = dest / "wheels"
    wheels.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pip", "download", "--quiet", "--no-deps",
           "--only-binary=:all:", "--python-version", "3.11", "--dest", str(wheels)]
    for tag in PLATFORMS[platform]:
        cmd += ["--platform", tag]
    cmd += [f"{name}=={version}" for name, version in versions.items()]
    subprocess.run(cmd, check=True)
    return sorted(p.name for p in wheels.glob("*.whl"))


def write_manifest(dest, wheel_names, platform):
    text = (dest / "blender_manifest.toml").read_text()
    listing = "".join(f'  "./wheels/{name}",\n' for name in wheel_names)
    extra = f'\nplatforms = ["{platform}"]\n\nwheels = [\n{listing}]\n'
    # top-level keys must come before the first [table]
    head, sep, tail = text.partition("\n[")
    (dest / "blender_manifest.toml").write_text(head.rstrip() + "\n" + extra + sep + tail)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--platform", default="linux-x64", choices=sorted(PLATFORMS))
    p.add_argument("--out", default=str(ROOT / "dist"))
    p.add_argument("--blender-ext", required=True, help="path of Blender's blender_ext.py")
    args = p.parse_args(argv)
    staging = ROOT / "build" / "extension"
    copy_sources(staging)
    versions = runtime_closure()
    names = download_wheels(versions, args.platform, staging)
    write_manifest(staging, names, args.platform)
    os.makedirs(args.out, exist_ok=True)
    subprocess.run([sys.executable, args.blender_ext, "build", "--source-dir", str(staging),
                    "--output-dir", args.out, "--split-platforms"], check=True)
    print(f"{len(names)} wheels bundled for {args.platform}: "
          + ", ".join(f"{k} {v}" for k, v in versions.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
