"""Shared test set-up: numba cache and outputs in ignored folders; Blender tests marked."""

import os
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))

import pytest  # noqa: E402

DATA = ROOT / "tests" / "data"


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "tests/blender" in str(item.fspath).replace(os.sep, "/"):
            item.add_marker(pytest.mark.blender)


@pytest.fixture(scope="session")
def data_dir():
    """The Middlebury reference pairs copied into the repository (tests/data)."""
    return DATA
