"""A property test of the command line (issue 17): hypothesis draws a command, its arguments
and the state of the file system (outputs that exist as a folder or a file, outputs that are
inputs or lie inside them, files where folders are expected, protected folders, names too long)
and asserts, for every draw:

- the exit code is 0 or 2 and no traceback is printed;
- on 2, stderr holds exactly one line besides progress lines, ``scanlab: error: ...``;
- every input file is byte-identical afterwards, and nothing outside ``--out`` changed (the
  current folder, the home folder, the inputs' folder, every other path of the tree).

Derandomised (tests/conftest.py's ``ci`` profile, and ``derandomize=True`` here); no Blender
(the commands that start it are covered in tests/blender); 150 examples, about 30 s.
"""

import os
import re
import shutil
import tempfile

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from scanlab.jobs import cli

from .test_cli import _stereo_capture_folder
from .test_outputs import tree

PROGRESS = re.compile(r"^\[\d+:\d\d\] ")


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """data/ (the inputs), cwd/ and home/ with a file each; copied afresh for every example."""
    from scanlab.core.io.images import write_png
    from scanlab.core.io.pfm import write_pfm
    from scanlab.core.io.ply import write_ply
    root = tmp_path_factory.mktemp("property")
    d = root / "data"
    _stereo_capture_folder(d / "cap")
    rng = np.random.default_rng(0)
    img = rng.random((24, 32)).astype(np.float32)
    write_png(d / "left.png", img)
    write_png(d / "right.png", np.roll(img, -2, axis=1))
    write_pfm(d / "disp.pfm", np.full((24, 32), 2.0, np.float32))
    write_pfm(d / "gt.pfm", np.full((24, 32), 2.5, np.float32))
    pts = rng.random((200, 3))
    write_ply(d / "a.ply", pts)
    write_ply(d / "b.ply", pts + [0.01, 0.0, 0.0])
    assert cli.main(["export", str(d / "cap"), "--format", "middlebury", "--out",
                     str(d / "mb")]) == 0
    for sub in ("cwd", "home"):
        (root / sub).mkdir()
        (root / sub / "mine.txt").write_text("keep me")
    return root


#: Where --out points, relative to the example's root ("{r}"); "" and "." as given.
OUTS = ["cwd/out", "cwd/new/deeper/out", "", " ", ".", "..", "cwd", "home", "/", "{r}",
        "data", "data/cap", "data/cap/images", "data/cap/new", "data/left.png", "data/a.ply",
        "data/mb", "cwd/mine.txt", "cwd/mine.txt/below", "cwd/" + "n" * 300, "cwd/existing"]

#: What is at cwd/existing before the run.
EXISTING = [None, "folder", "file", "folder-with-link-to-input"]


#: The inputs of each command, under data/.
INPUTS = {"reconstruct": ["cap"], "stereo": ["left.png", "right.png"],
          "evaluate": ["disp.pfm", "gt.pfm"], "export": ["cap"], "import-capture": ["mb"],
          "align": ["a.ply", "b.ply"]}


def _inputs(data, command):
    """Every file and folder of the command's inputs (relative to data/)."""
    t = tree(data)
    return {k: v for k, v in t.items()
            if any(k == i or k.startswith(i + os.sep) for i in INPUTS[command])}


def _argv(command, d, out, extra):
    return {
        "reconstruct": ["reconstruct", f"{d}/cap", "--method", "ssd"],
        "stereo": ["stereo", f"{d}/left.png", f"{d}/right.png", "--max-disp", "4"],
        "evaluate": ["evaluate", f"{d}/disp.pfm", f"{d}/gt.pfm"],
        "export": ["export", f"{d}/cap", "--format", "colmap"],
        "import-capture": ["import-capture", f"{d}/mb"],
        "align": ["align", f"{d}/a.ply", f"{d}/b.ply"],
    }[command] + (["--error-image", out] if command == "evaluate" else ["--out", out]) + extra


#: Extra arguments, some invalid for some commands (argparse refuses them: exit 2).
EXTRAS = [[], ["--set", "window=abc"], ["--set", "max_disparity=3"],
          ["--set", "median=3"], ["--max-disp", "-1"], ["--threshold", "-1"],
          ["--threshold", "nan"], ["--method", "nope"], ["--format", "zip"], ["--trim", "2"]]


def _changed_outside(before, after, out_rel):
    """Paths whose content changed, appeared or vanished, other than --out and below it."""
    keys = set(before) | set(after)
    changed = {k for k in keys if before.get(k, "<absent>") != after.get(k, "<absent>")}
    if out_rel is None:
        return sorted(changed)
    made_for_it = {k for k in changed if k not in before and after[k] is None and
                   out_rel.startswith(k + os.sep)}  # the new parent folders of --out
    return sorted(k for k in changed - made_for_it
                  if k != out_rel and not k.startswith(out_rel + os.sep))


@settings(max_examples=150, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(command=st.sampled_from(["reconstruct", "stereo", "evaluate", "export",
                                "import-capture", "align"]),
       out=st.sampled_from(OUTS), existing=st.sampled_from(EXISTING), force=st.booleans(),
       extra=st.lists(st.sampled_from(EXTRAS), max_size=2).map(lambda xs: sum(xs, [])))
def test_the_command_line_never_loses_data(template, capsys, command, out, existing, force,
                                           extra):
    root = tempfile.mkdtemp(prefix="prop-", dir=os.path.dirname(template))
    old_cwd, old_home = os.getcwd(), os.environ.get("HOME")
    try:
        shutil.copytree(template, root, dirs_exist_ok=True)
        target = os.path.join(root, "cwd", "existing")
        if existing == "folder":
            os.makedirs(os.path.join(target, "sub"))
            with open(os.path.join(target, "sub", "old.txt"), "w") as f:
                f.write("earlier output")
        elif existing == "file":
            with open(target, "w") as f:
                f.write("earlier output")
        elif existing == "folder-with-link-to-input":
            os.makedirs(target)
            os.symlink(os.path.join(root, "data", "cap"), os.path.join(target, "cap"))
        os.chdir(os.path.join(root, "cwd"))
        os.environ["HOME"] = os.path.join(root, "home")
        out_arg = out.replace("{r}", root)
        if out not in ("", " ", ".", "..", "/") and not out.startswith("{r}"):
            out_arg = os.path.join(root, out)
        full = os.path.abspath(out_arg) if out_arg.strip() else None
        out_rel = os.path.relpath(full, root) if full and full.startswith(root + os.sep) \
            else None
        inputs_before = _inputs(os.path.join(root, "data"), command)
        before = tree(root)
        argv = _argv(command, os.path.join(root, "data"), out_arg,
                     extra + (["--force"] if force else []))
        try:
            code = cli.main(argv)
        except SystemExit as exit_:  # argparse refusing an argument of another command
            code = exit_.code
        err = capsys.readouterr().err
        assert code in (0, 2), (argv, code, err)
        assert "Traceback" not in err, (argv, err)
        lines = [ln for ln in err.strip().splitlines() if not PROGRESS.match(ln)]
        if code == 2:
            usage = [ln for ln in lines if ln.startswith("scanlab: error:") or
                     ln.startswith("usage:") or "error:" in ln]
            assert usage and len([ln for ln in lines if "error:" in ln]) == 1, (argv, err)
            if not any(ln.startswith("usage:") for ln in lines):  # argparse prints usage first
                assert len(lines) == 1, (argv, err)
        else:
            assert not any("error" in ln for ln in lines), (argv, err)
        after = tree(os.path.join(root, "data"))  # a new output inside it is allowed
        assert {k: after.get(k, "<absent>") for k in inputs_before} == inputs_before, argv
        assert _changed_outside(before, tree(root), out_rel) == [], (argv, code, err)
    finally:
        os.chdir(old_cwd)
        if old_home is None:
            os.environ.pop("HOME", None)
        else:
            os.environ["HOME"] = old_home
        shutil.rmtree(root, ignore_errors=True)
