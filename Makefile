# ScanLab: make setup | demo | test | bench | extension | extension-wheels | test-compat
# The main venv runs the newest Blender LTS (bpy 5.2, Python 3.13). Python 3.13 is found on PATH,
# then under pyenv (these machines keep it there without putting it on PATH).
PYTHON_VERSION := 3.13
PYTHON ?= $(shell for p in python$(PYTHON_VERSION) $$(pyenv root 2>/dev/null)/versions/$(PYTHON_VERSION)*/bin/python$(PYTHON_VERSION) $$HOME/.pyenv/versions/$(PYTHON_VERSION)*/bin/python$(PYTHON_VERSION) /usr/bin/python$(PYTHON_VERSION); do "$$p" -c 'import sys; assert sys.version_info[:2] == ($(subst .,$(comma),$(PYTHON_VERSION)))' >/dev/null 2>&1 && { echo "$$p"; break; }; done)
comma := ,
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export NUMBA_CACHE_DIR := $(CURDIR)/.cache/numba
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: setup demo test test-core test-blender bench extension extension-wheels test-compat clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.txt
	@test -n "$(PYTHON)" || { echo "need Python $(PYTHON_VERSION) (the bpy 5.2 wheel requires it): put python$(PYTHON_VERSION) on PATH or install it with pyenv"; exit 1; }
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

# deliberate breakages of the core, each run against its family's tests (not part of test)
mutants: setup
	$(PY) tools/mutants.py $(MUTANTS)

bench: setup
	$(PY) -m pip install -q -r bench/requirements.txt
	@ldconfig -p | grep -q libusb-1.0 || { command -v apt-get >/dev/null && (apt-get install -y -q libusb-1.0-0 >/dev/null 2>&1 || (apt-get update -q >/dev/null && apt-get install -y -q libusb-1.0-0 >/dev/null)); } || echo "libusb-1.0-0 missing: the Open3D comparisons will be skipped"
	$(PY) -m bench $(BENCH)

# Blender's own extension tool, inside the bpy wheel
BLENDER_EXT = $(firstword $(wildcard $(VENV)/lib/python*/site-packages/bpy/*/scripts/addons_core/bl_pkg/cli/blender_ext.py))

extension: setup
	mkdir -p dist
	$(PY) $(BLENDER_EXT) build --source-dir . --output-dir dist

VERSION := $(shell sed -n 's/^version = "\(.*\)"/\1/p' blender_manifest.toml)

# the zips with the wheels of numba, OpenCV, scikit-image, xatlas and scipy for Python 3.11
# (Blender 4.5) and 3.13 (5.2, 5.3), one per platform (PLATFORM=linux-x64 for one), for a
# Blender whose Python lacks them: dist/scanlab-$(VERSION)-<platform>.zip
PLATFORM ?= linux-x64 windows-x64 macos-arm64
extension-wheels: setup
	$(PY) tools/extension_wheels.py --platform $(PLATFORM) --out dist --blender-ext $(BLENDER_EXT)

# each Blender of the support matrix in a fresh venv with only its bpy (under .cache/compat):
# the zips installed through the extension system, every rig, the README's operator script
# (COMPAT_VERSIONS=4.5.18 for one; tests/compat/matrix.py)
COMPAT_VERSIONS ?= 4.5.18 5.2.4 5.3.1
test-compat: setup
	$(MAKE) --no-print-directory extension-wheels PLATFORM=linux-x64
	$(MAKE) --no-print-directory extension
	$(PY) tests/compat/matrix.py --zip dist/scanlab-$(VERSION)-linux_x64.zip \
	  --plain dist/scanlab-$(VERSION).zip --versions $(COMPAT_VERSIONS)

clean:
	rm -rf out dist build .cache .pytest_cache
