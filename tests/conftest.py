"""Shared test set-up: numba cache and outputs in ignored folders; Blender tests marked; the
test dependencies that ``make setup`` installs are required; hypothesis derandomised."""

import importlib.util
import os
import pathlib

ROOT = pathlib.Path(__file__).resolve().parent.parent
os.environ.setdefault("NUMBA_CACHE_DIR", str(ROOT / ".cache" / "numba"))

import pytest  # noqa: E402

DATA = ROOT / "tests" / "data"

#: import name -> requirement that ``make setup`` installs (requirements.txt). A missing one
#: fails the run with one line naming it: a skipped test would let ``make test`` pass without
#: testing what it skipped.
REQUIRED = {"bpy": "bpy", "numba": "numba", "cv2": "opencv-python-headless",
            "skimage": "scikit-image", "xatlas": "xatlas", "dask": "dask",
            "distributed": "distributed", "hypothesis": "hypothesis", "scipy": "scipy",
            "maxflow": "PyMaxflow", "gco": "gco-wrapper"}
#: A developer without the bpy wheel may leave out the Blender tests explicitly; the summary
#: says how many were left out. Refused under CI.
WITHOUT_BLENDER = "SCANLAB_TESTS_WITHOUT_BLENDER"



def _hypothesis_profiles():
    """Property-based tests: the same examples on every run (derandomize: the seed comes from
    each test's own source), no example database carried between runs. HYPOTHESIS_PROFILE=
    explore searches with fresh random examples on a developer's machine."""
    from hypothesis import settings
    settings.register_profile("ci", derandomize=True, database=None, print_blob=True)
    settings.register_profile("explore", derandomize=False)
    settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


def _without_blender():
    return os.environ.get(WITHOUT_BLENDER, "") not in ("", "0")


def missing_dependencies():
    """Requirements of the test run that cannot be found, as 'module (requirement)'."""
    skip = {"bpy"} if _without_blender() else set()
    return [f"{mod} ({req})" for mod, req in REQUIRED.items()
            if mod not in skip and importlib.util.find_spec(mod) is None]


def pytest_configure(config):
    if _without_blender() and os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        raise pytest.UsageError(f"{WITHOUT_BLENDER} is for developers without bpy; CI runs "
                                f"the Blender tests")
    missing = missing_dependencies()
    if missing:
        raise pytest.UsageError(f"test dependencies missing: {', '.join(missing)}; run make "
                                f"setup (or pip install -r requirements.txt)")
    _hypothesis_profiles()


def pytest_ignore_collect(collection_path, config):
    if _without_blender() and collection_path.name == "blender" and \
            collection_path.parent == ROOT / "tests":
        config._scanlab_blender_left_out = True
        return True
    return None


def pytest_report_header(config):
    from hypothesis import settings
    line = f"hypothesis profile: {settings._current_profile}"
    if _without_blender():
        line += f"; {WITHOUT_BLENDER} is set: the Blender tests (tests/blender) are left out"
    return line


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    if getattr(config, "_scanlab_blender_left_out", False):
        terminalreporter.write_line(f"{WITHOUT_BLENDER} is set: tests/blender was not run",
                                    yellow=True)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "tests/blender" in str(item.fspath).replace(os.sep, "/"):
            item.add_marker(pytest.mark.blender)


@pytest.fixture(scope="session")
def data_dir():
    """The Middlebury reference pairs copied into the repository (tests/data)."""
    return DATA
