"""Blender tests: bpy in-process (the PyPI module), headless, small renders."""

import bpy  # noqa: F401  (required: tests/conftest.py names it if missing)
import pytest


@pytest.fixture
def empty_scene():
    """A fresh empty Cycles scene."""
    from scanlab.addon.scene import reset_scene
    return reset_scene()


@pytest.fixture
def fast_render():
    """A function setting fast, deterministic Cycles settings for test renders."""
    def apply(scene, samples=8):
        scene.render.engine = "CYCLES"
        scene.cycles.device = "CPU"
        scene.cycles.samples = samples
        scene.cycles.use_denoising = False
        scene.cycles.use_adaptive_sampling = False
    return apply
