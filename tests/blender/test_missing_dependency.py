"""The plain zip in a Blender whose Python lacks a dependency: one line naming the package and
the self-contained zip to use, only the preferences registered (showing that line), no
traceback; unregister leaves nothing. (In a stock Blender for real: tests/compat/matrix.py.)"""

import re

import bpy

import scanlab


def _names():
    return (sorted(n for n in dir(bpy.types) if n.upper().startswith("SCANLAB")),
            sorted(dir(bpy.ops.scanlab)), hasattr(bpy.types.Scene, "scanlab"))


def test_missing_dependency_gives_one_line_and_registers_only_the_preferences(monkeypatch,
                                                                             capfd):
    assert _names() == ([], [], False)
    monkeypatch.setattr(scanlab, "DEPENDENCIES",
                        (*scanlab.DEPENDENCIES, ("scanlab_no_such_module", "no-such-package")))
    assert scanlab.missing_dependencies() == ["no-such-package"]
    capfd.readouterr()
    scanlab.register()
    try:
        out, err = capfd.readouterr()
        lines = err.strip().splitlines()
        assert len(lines) == 1 and out == "", (out, err)
        assert re.fullmatch(r"ScanLab: no-such-package is not in Blender's Python; install the "
                            r"self-contained scanlab-0\.1\.0-(linux|windows|macos)_(x64|arm64)"
                            r"\.zip .*", lines[0]), lines
        assert _names() == ([], [], False)  # no operator, panel or property
        from scanlab.addon import preferences
        assert preferences.SCANLAB_AP_preferences.is_registered  # shows the line
        assert preferences.MISSING == [lines[0]]
    finally:
        scanlab.unregister()
    assert _names() == ([], [], False)
    from scanlab.addon import preferences
    assert preferences.MISSING == [] and not preferences.SCANLAB_AP_preferences.is_registered


def test_nothing_missing_in_the_development_venv():
    assert scanlab.missing_dependencies() == []
