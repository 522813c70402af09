# Developer entry points. CI runs `make test` through .ci/run.
SHELL := /bin/bash
.DEFAULT_GOAL := test

VENV := .venv
PY := $(VENV)/bin/python
# Reinstalls happen only when the lock or the package metadata change.
STAMP := $(VENV)/.goral-installed
# Only PyPI: --isolated ignores pip config files and PIP_* variables (mirrors,
# find-links, extra indexes), and the index is named explicitly.
PIP := $(PY) -m pip --isolated --disable-pip-version-check --no-input --timeout 60 -q
INDEX := --index-url https://pypi.org/simple

.PHONY: venv test demo bench extension clean distclean

venv: $(STAMP)

$(PY):
	@python=$$(command -v python3.11) || { \
	  echo "make: python3.11 not found on PATH; Goral needs Python 3.11 (bpy 5.0 is built for it)" >&2; \
	  exit 1; }; \
	echo "Creating $(VENV) with $$python"; \
	"$$python" -m venv $(VENV)

$(STAMP): requirements.lock pyproject.toml | $(PY)
	@echo "Installing requirements.lock and goral (editable) into $(VENV)"
	@$(PIP) install $(INDEX) --no-deps -r requirements.lock
	@$(PIP) install --no-index --no-deps --no-build-isolation -e .
	@out=$$($(PIP) check 2>&1) || { echo "$$out" >&2; echo "make: requirements.lock is incomplete or inconsistent" >&2; exit 1; }
	@touch $@

# -P keeps the repo root off sys.path: tests see goral as installed, never a
# top-level `core` that happens to be importable from the checkout.
test: venv
	$(PY) -P -m pytest -q

demo: venv
	$(PY) -m goral bake sample_scenes/cornell_box.blend -o out/cornell_box_baked.blend \
	  --render out/cornell_box.exr --render out/cornell_box.png --report out/cornell_box_report.json

bench: venv
	@test -f bench/run.py || { echo "make: bench/run.py does not exist yet; benchmarks land with their issue" >&2; exit 1; }
	$(PY) bench/run.py --out out/bench

# The Blender extension: dist/goral-<version>-<platform>.zip for each platform (or those
# in PLATFORMS), with the wheels of packaging/wheels.lock fetched from PyPI.
PLATFORMS ?= linux-x64 windows-x64 macos-arm64 macos-x64
extension: venv
	$(PY) packaging/extension.py --platforms $(PLATFORMS)

clean:
	rm -rf out build dist .pytest_cache *.egg-info
	find . \( -path ./.venv -o -path ./.git \) -prune -o -type d \( -name __pycache__ -o -name .pytest_cache \) -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
