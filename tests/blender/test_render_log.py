"""Blender's render log ("Saved: ...") stays off the console of a script using the capture,
unless SCANLAB_RENDER_LOG=1 or the "Show render log" preference asks for it."""

import types

import numpy as np
import pytest

import bpy

from scanlab.addon import capture


@pytest.fixture
def tiny_scene(empty_scene, fast_render):
    fast_render(empty_scene, samples=1)
    bpy.ops.mesh.primitive_plane_add(rotation=(np.pi / 2, 0, 0))
    bpy.ops.object.camera_add(location=(0, -5, 0), rotation=(np.pi / 2, 0, 0))
    empty_scene.camera = bpy.context.object
    empty_scene.render.resolution_x, empty_scene.render.resolution_y = 16, 12
    return empty_scene


def _render_output(scene, path, capfd):
    capfd.readouterr()
    capture._render(scene, str(path))
    out, err = capfd.readouterr()
    return out + err


def test_render_log_is_hidden_by_default(tiny_scene, tmp_path, capfd, monkeypatch):
    monkeypatch.delenv("SCANLAB_RENDER_LOG", raising=False)
    printed = _render_output(tiny_scene, tmp_path / "a.png", capfd)
    assert (tmp_path / "a.png").is_file()
    assert "Saved:" not in printed and "Fra:" not in printed, printed


@pytest.mark.parametrize("value", ["1", "yes"])
def test_render_log_shown_when_the_environment_asks(tiny_scene, tmp_path, capfd, monkeypatch,
                                                    value):
    monkeypatch.setenv("SCANLAB_RENDER_LOG", value)
    assert "Saved:" in _render_output(tiny_scene, tmp_path / "b.png", capfd)


def test_the_preference_decides_unless_the_environment_does(monkeypatch):
    prefs = types.SimpleNamespace(show_render_log=True)
    monkeypatch.setattr(capture.preferences, "get", lambda context=None: prefs)
    monkeypatch.delenv("SCANLAB_RENDER_LOG", raising=False)
    assert capture.render_log_shown()
    prefs.show_render_log = False
    assert not capture.render_log_shown()
    monkeypatch.setenv("SCANLAB_RENDER_LOG", "1")
    assert capture.render_log_shown()
    prefs.show_render_log = True
    monkeypatch.setenv("SCANLAB_RENDER_LOG", "0")
    assert not capture.render_log_shown()
    monkeypatch.setattr(capture.preferences, "get", lambda context=None: None)  # plain import
    monkeypatch.delenv("SCANLAB_RENDER_LOG")
    assert not capture.render_log_shown()


def test_the_preference_shows_the_render_log(tiny_scene, tmp_path, capfd, monkeypatch):
    monkeypatch.delenv("SCANLAB_RENDER_LOG", raising=False)
    prefs = types.SimpleNamespace(show_render_log=True)
    monkeypatch.setattr(capture.preferences, "get", lambda context=None: prefs)
    assert "Saved:" in _render_output(tiny_scene, tmp_path / "c.png", capfd)
