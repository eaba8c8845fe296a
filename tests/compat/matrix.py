"""The support matrix: each Blender version in a fresh venv with only its ``bpy``.

    python tests/compat/matrix.py --zip dist/scanlab-0.1.0-linux_x64.zip [--versions 4.5.18 ...]

For each version: a venv under ``--work`` (default ``.cache/compat``, kept between runs; it
holds nothing but ``bpy`` and what ``bpy`` requires, as a stock Blender has only its own
numpy), then ``in_blender.py`` in it: the self-contained zip installed through the extension
system, every rig kind added and captured small, the README's operator script for a
structured-light rig (``gray_code``) and for a stereo rig (``ssd``), each reconstruction read
back, unregister.
Blender's render log must not reach the script's stdout or stderr. The outcome of every
version goes to ``--work/matrix.json`` and a table on stdout; the exit code is 1 when a version
failed. ``make test-compat`` runs it.
"""

import argparse
import glob
import importlib.util
import json
import os
import pathlib
import re
import shutil
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[2]
HERE = pathlib.Path(__file__).resolve().parent

#: bpy version -> (Python it needs, what the README calls it). The newest release at the time
#: of writing (5.3.1) is in the matrix; add a row when a newer one appears. 5.0 and 5.1 lie
#: between the versions studios run; ``make test-compat`` runs the first three by default.
MATRIX = {
    "4.5.18": ("3.11", "4.5 LTS"),
    "5.2.4": ("3.13", "5.2 LTS"),
    "5.3.1": ("3.13", "5.3"),
    "5.0.1": ("3.11", "5.0"),
    "5.1.2": ("3.13", "5.1"),
}

#: Lines of Blender's render log (4.x prints "Fra:" / "Saved:", 5.x "render | Saved: ...").
RENDER_LOG = re.compile(r"^(Fra:|Saved:|\s*Time: )|\|\s+Saved: ", re.M)


def find_python(version):
    """A ``pythonX.Y`` on PATH, or under pyenv (as the Makefile finds it), or None."""
    candidates = [shutil.which(f"python{version}")]
    roots = [os.environ.get("PYENV_ROOT"), os.path.expanduser("~/.pyenv")]
    try:
        roots.insert(0, subprocess.run(["pyenv", "root"], capture_output=True, text=True,
                                       check=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        pass
    for root in filter(None, roots):
        candidates += sorted(glob.glob(f"{root}/versions/{version}*/bin/python{version}"),
                             reverse=True)
    candidates.append(f"/usr/bin/python{version}")
    for path in filter(None, candidates):
        try:
            out = subprocess.run([path, "-c", "import sys; print('%d.%d' % sys.version_info[:2])"],
                                 capture_output=True, text=True, timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            continue
        if out.returncode == 0 and out.stdout.strip() == version:
            return path
    return None


def venv_with_only_bpy(work, bpy_version, python_version):
    """``work/venv-<bpy>``: a venv with ``bpy==<bpy_version>`` and nothing else of ours."""
    venv = work / f"venv-{bpy_version}"
    py = venv / "bin" / "python"
    stamp = venv / ".installed"
    if stamp.is_file():
        return py
    python = find_python(python_version)
    if python is None:
        raise RuntimeError(f"bpy {bpy_version} needs Python {python_version}: put "
                           f"python{python_version} on PATH or install it with pyenv")
    shutil.rmtree(venv, ignore_errors=True)
    subprocess.run([python, "-m", "venv", str(venv)], check=True)
    cmd = [str(py), "-m", "pip", "install", "-q", "--only-binary=:all:", f"bpy=={bpy_version}"]
    wheelhouse = work / "wheelhouse"  # a local copy of the bpy wheels saves the download
    if wheelhouse.is_dir():
        cmd += ["--find-links", str(wheelhouse)]
    subprocess.run(cmd, check=True)
    stamp.write_text(bpy_version + "\n")
    return py


#: The README's operator script as written and with a stereo rig: (file, kind, method, the
#: least fraction of points within 1 % of the diagonal). Measured on 4.5.18, 5.2.4 and 5.3.1
#: at 96x72, 4 samples: gray_code 0.994, ssd 0.550.
SCRIPTS = (("structured_light_ops.py", "structured_light", "gray_code", 0.9),
           ("stereo_ops.py", "stereo", "ssd", 0.4))


def operator_scripts(dest):
    """The README's operator script for each of :data:`SCRIPTS`, at the tests' image size;
    returns ``["path=minimum", ...]`` for ``in_blender.py``."""
    spec = importlib.util.spec_from_file_location(
        "readme_script", ROOT / "tests" / "blender" / "test_readme_script.py")
    readme = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(readme)
    text = readme.small(readme.readme_script("scan_it_ops.py"))
    assert 'kind="structured_light"' in text and 'method="gray_code"' in text, \
        "the README's operator script changed: update SCRIPTS"
    dest.mkdir(parents=True, exist_ok=True)
    args = []
    for name, kind, method, minimum in SCRIPTS:
        body = text.replace('kind="structured_light"', f'kind="{kind}"').replace(
            'method="gray_code"', f'method="{method}"')
        (dest / name).write_text(body)
        args.append(f"{dest / name}={minimum}")
    return args


def run_version(work, bpy_version, zip_path, timeout, plain=None):
    python_version, label = MATRIX[bpy_version]
    t0 = time.perf_counter()
    record = {"bpy": bpy_version, "label": label, "python": python_version}
    try:
        py = venv_with_only_bpy(work, bpy_version, python_version)
    except (RuntimeError, subprocess.CalledProcessError) as err:
        return {**record, "ok": False, "error": f"venv: {err}"}
    run = work / f"run-{bpy_version}"
    shutil.rmtree(run, ignore_errors=True)
    run.mkdir(parents=True)
    scripts = operator_scripts(run / "scripts")
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "SCANLAB_RENDER_LOG", "VIRTUAL_ENV", "PYTHONHOME")}
    env.update(BLENDER_USER_RESOURCES=str(run / "user"), PYTHONNOUSERSITE="1",
               NUMBA_CACHE_DIR=str(work / f"numba-{bpy_version}"))
    try:
        res = subprocess.run([str(py), str(HERE / "in_blender.py"),
                              *(["--plain", str(plain)] if plain else []), str(zip_path),
                              str(run), *scripts], cwd=run, env=env, capture_output=True,
                             text=True, timeout=timeout)
        stdout, stderr, code = res.stdout, res.stderr, res.returncode
    except subprocess.TimeoutExpired as err:
        stdout = err.stdout.decode() if isinstance(err.stdout, bytes) else (err.stdout or "")
        stderr = err.stderr.decode() if isinstance(err.stderr, bytes) else (err.stderr or "")
        code = f"timeout after {timeout} s"
    (run / "stdout.txt").write_text(stdout)
    (run / "stderr.txt").write_text(stderr)
    line = next((s for s in stdout.splitlines() if s.startswith("COMPAT_RESULT ")), None)
    result = json.loads(line.split(" ", 1)[1]) if line else {"ok": False, "steps": []}
    log_lines = RENDER_LOG.findall(stdout) + RENDER_LOG.findall(stderr)
    record.update(result, seconds=round(time.perf_counter() - t0, 1),
                  render_log_lines=len(log_lines), exit=code)
    if log_lines:
        record["ok"] = False
        record["error"] = f"{len(log_lines)} lines of Blender's render log reached the console"
    if not line:
        record["error"] = f"no result line (exit {code}): {stderr[-1500:]}"
    return record


def table(records):
    rows = ["| Blender | Python | numpy | result | gray_code within 1 % | ssd within 1 % | s |",
            "| --- | --- | --- | --- | --- | --- | --- |"]
    for r in records:
        steps = {s["step"]: s for s in r.get("steps", [])}
        env = steps.get("only bpy", {}).get("detail", {})

        def within(name):
            v = steps.get(name, {}).get("detail", {}).get("within_1pct")
            return "-" if v is None else f"{100 * v:.1f} %"
        failed = next((s for s in r.get("steps", []) if not s["ok"]), None)
        outcome = "passed" if r["ok"] else (
            f"FAILED at {failed['step']}: {failed['error'][:80]}" if failed else
            f"FAILED: {r.get('error', '')[:80]}")
        outcome = " ".join(outcome.split()).replace("|", "/")
        rows.append(f"| {env.get('blender', r['bpy'])} | {env.get('python', r['python'])} | "
                    f"{env.get('numpy', '-')} | {outcome} | {within('structured_light_ops')} | "
                    f"{within('stereo_ops')} | {r.get('seconds', '-')} |")
    return "\n".join(rows)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--zip", required=True, help="the self-contained zip (make extension-wheels)")
    p.add_argument("--plain", help="the plain zip (make extension): must name what is missing")
    p.add_argument("--versions", nargs="+", default=list(MATRIX)[:3], choices=list(MATRIX))
    p.add_argument("--work", default=str(ROOT / ".cache" / "compat"))
    p.add_argument("--timeout", type=float, default=1500, help="seconds per version")
    args = p.parse_args(argv)
    work = pathlib.Path(args.work).resolve()
    work.mkdir(parents=True, exist_ok=True)
    zip_path = pathlib.Path(args.zip).resolve()
    if not zip_path.is_file():
        p.error(f"{zip_path} does not exist: make extension-wheels PLATFORM=linux-x64 first")
    records = []
    for version in args.versions:
        print(f"Blender {version} ({MATRIX[version][1]}, Python {MATRIX[version][0]}) ...",
              flush=True)
        records.append(run_version(work, version, zip_path, args.timeout,
                                   args.plain and pathlib.Path(args.plain).resolve()))
        r = records[-1]
        print(f"  {'passed' if r['ok'] else 'FAILED'} in {r.get('seconds')} s"
              + ("" if r["ok"] else f": {r.get('error') or ''} (see {work}/run-{version})"),
              flush=True)
        for s in r.get("steps", []):
            print(f"    {'ok  ' if s['ok'] else 'FAIL'} {s['step']:28s} {s['s']:7.1f} s"
                  + ("" if s["ok"] else f"\n{s['traceback']}"), flush=True)
    (work / "matrix.json").write_text(json.dumps(records, indent=1) + "\n")
    print(table(records))
    passed = sum(r["ok"] for r in records)
    print(f"{passed} passed, {len(records) - passed} failed")
    return 0 if passed == len(records) else 1


if __name__ == "__main__":
    sys.exit(main())
