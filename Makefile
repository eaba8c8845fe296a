# ScanLab: make setup | demo | test | bench | extension
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export NUMBA_CACHE_DIR := $(CURDIR)/.cache/numba
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup demo test test-core test-blender bench extension extension-wheels clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.txt
	@command -v $(PYTHON) >/dev/null || { echo "need $(PYTHON) (Python 3.11, as the bpy 5.0.1 wheel requires)"; exit 1; }
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip "setuptools>=68"
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps --no-build-isolation -e .
	$(PY) -c "import scanlab, sys; assert 'bpy' not in sys.modules"
	touch $(STAMP)

demo: setup
	$(VENV)/bin/scanlab demo --out out/demo --force

test: setup
	$(PY) -m pytest -q -ra --durations=15 $(PYTEST_ARGS)

test-core: setup
	$(PY) -m pytest -q -m "not blender" $(PYTEST_ARGS)

test-blender: setup
	$(PY) -m pytest -q -m blender $(PYTEST_ARGS)

bench: setup
	$(PY) -m pip install -q -r bench/requirements.txt
	@ldconfig -p | grep -q libusb-1.0 || { command -v apt-get >/dev/null && (apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -q >/dev/null && apt-get install -y -q libusb-1.0-0 >/dev/null)); } || echo "libusb-1.0-0 missing: the Open3D comparisons will be skipped"
	$(PY) -m bench $(BENCH)

extension: setup
	mkdir -p dist
	$(PY) $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py build --source-dir . --output-dir dist

# the zip with the wheels of numba, OpenCV, scikit-image, xatlas and scipy for one platform
# (PLATFORM=linux-x64|windows-x64|macos-arm64), for a Blender whose Python lacks them
PLATFORM ?= linux-x64
extension-wheels: setup
	$(PY) tools/extension_wheels.py --platform $(PLATFORM) --out dist --blender-ext $(VENV)/lib/python3.11/site-packages/bpy/5.0/scripts/addons_core/bl_pkg/cli/blender_ext.py

clean:
	rm -rf out dist build .cache .pytest_cache
