# Developer entry points. CI runs `make test` through .ci/run.
SHELL := /bin/bash
.DEFAULT_GOAL := test

VENV := .venv
PY := $(VENV)/bin/python
# The second environment: Blender 4.5 LTS on Python 3.11, for the extension's tests.
LTS := .venv-lts
LTS_PY := $(LTS)/bin/python
# Reinstalls happen only when the lock or the package metadata change.
STAMP := $(VENV)/.goral-installed
LTS_STAMP := $(LTS)/.goral-installed
# Only PyPI: --isolated ignores pip config files and PIP_* variables (mirrors,
# find-links, extra indexes), and the index is named explicitly.
PIP_FLAGS := --isolated --disable-pip-version-check --no-input --timeout 60 -q
INDEX := --index-url https://pypi.org/simple
# A Python of the given version: on PATH, or one pyenv installed (pyenv's shims answer
# only for the versions it has made global).
find_python = $$(p=$$(command -v python$(1) 2>/dev/null); \
  if [ -n "$$p" ] && "$$p" -c '' 2>/dev/null; then echo "$$p"; \
  else ls -d $${PYENV_ROOT:-$$HOME/.pyenv}/versions/$(1).*/bin/python$(1) 2>/dev/null | sort -V | tail -n 1; fi)
# A marker of the Python each environment was made with: an older .venv (Python 3.11,
# before Blender 5.3) is made anew rather than reinstalled into.
MARK := $(VENV)/.python-3.13
LTS_MARK := $(LTS)/.python-3.11

.PHONY: venv venv-lts test demo bench extension extension-lock clean distclean

venv: $(STAMP)
venv-lts: $(LTS_STAMP)

$(MARK):
	@python=$(call find_python,3.13); [ -n "$$python" ] || { \
	  echo "make: python3.13 not found (PATH or pyenv); Goral's environment needs Python 3.13 (bpy 5.3)" >&2; \
	  exit 1; }; \
	echo "Creating $(VENV) with $$python"; \
	rm -rf $(VENV) && "$$python" -m venv $(VENV) && touch $@

$(LTS_MARK):
	@python=$(call find_python,3.11); [ -n "$$python" ] || { \
	  echo "make: python3.11 not found (PATH or pyenv); the Blender 4.5 LTS tests need Python 3.11" >&2; \
	  exit 1; }; \
	echo "Creating $(LTS) with $$python"; \
	rm -rf $(LTS) && "$$python" -m venv $(LTS) && touch $@

$(STAMP): requirements.lock pyproject.toml | $(MARK)
	@echo "Installing requirements.lock and goral (editable) into $(VENV)"
	@$(PY) -m pip $(PIP_FLAGS) install $(INDEX) --no-deps -r requirements.lock
	@$(PY) -m pip $(PIP_FLAGS) install --no-index --no-deps --no-build-isolation -e .
	@out=$$($(PY) -m pip $(PIP_FLAGS) check 2>&1) || { echo "$$out" >&2; echo "make: requirements.lock is incomplete or inconsistent" >&2; exit 1; }
	@touch $@

$(LTS_STAMP): requirements-lts.lock pyproject.toml | $(LTS_MARK)
	@echo "Installing requirements-lts.lock and goral (editable) into $(LTS)"
	@$(LTS_PY) -m pip $(PIP_FLAGS) install $(INDEX) --no-deps -r requirements-lts.lock
	@$(LTS_PY) -m pip $(PIP_FLAGS) install --no-index --no-deps --no-build-isolation -e .
	@out=$$($(LTS_PY) -m pip $(PIP_FLAGS) check 2>&1) || { echo "$$out" >&2; echo "make: requirements-lts.lock is incomplete or inconsistent" >&2; exit 1; }
	@touch $@

# -P keeps the repo root off sys.path: tests see goral as installed, never a
# top-level `core` that happens to be importable from the checkout. The whole suite on
# Blender 5.3, then the extension's tests on Blender 4.5 LTS, whose soak session is 12
# bakes rather than 50 (memory growth is measured on 5.3; 50 bakes there take 75 s).
test: venv venv-lts
	$(PY) -P -m pytest -q --durations=25
	GORAL_SOAK_BAKES=12 $(LTS_PY) -P -m pytest -q tests/addon tests/test_extension.py

demo: venv
	$(PY) -m goral bake sample_scenes/cornell_box.blend -o out/cornell_box_baked.blend \
	  --render out/cornell_box.exr --render out/cornell_box.png --report out/cornell_box_report.json

bench: venv
	@test -f bench/run.py || { echo "make: bench/run.py does not exist yet; benchmarks land with their issue" >&2; exit 1; }
	$(PY) bench/run.py --out out/bench

# The Blender extension: dist/goral-<version>-<platform>-python<3.11|3.13>.zip for each
# platform (or those in PLATFORMS) and Blender line, with the wheels of
# packaging/locks/<platform>.lock fetched from PyPI. extension-lock writes those locks
# from packaging/wheels.lock (after changing it).
PLATFORMS ?= linux-x64 windows-x64 macos-arm64 macos-x64
extension: venv
	$(PY) packaging/extension.py --platforms $(PLATFORMS)

extension-lock: venv
	$(PY) packaging/resolve.py --platforms $(PLATFORMS)

clean:
	rm -rf out build dist .pytest_cache *.egg-info
	find . \( -path ./.venv -o -path ./.git \) -prune -o -type d \( -name __pycache__ -o -name .pytest_cache \) -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV) $(LTS)
