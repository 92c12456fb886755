# bathy_fix developer entry points.  From a fresh clone: `make test`, `make demo`.
#
# The venv is built by this Makefile (Python 3.11, pinned requirements.txt).  The package is
# installed into it NON-editable with `pip install --no-deps .` because pip's PEP 660 editable
# install skips setup.py's data_files, and the ament index marker
# (.venv/share/ament_index/resource_index/packages/bathy_fix) and share/bathy_fix/package.xml
# must exist for ament_index_python.  pip builds a wheel, so setup.cfg's [install]
# install_scripts / [develop] script_dir (read only by `setup.py install/develop`, i.e. by
# colcon) do not apply: the console scripts land in .venv/bin as usual.  Tests run from the
# repo root, so `python -m pytest` imports bathy_fix from the source tree; the installed copy
# (console scripts, share/) is refreshed whenever a package file changes.

SHELL := /bin/bash
.SHELLFLAGS := -eu -o pipefail -c
.DEFAULT_GOAL := test

PYTHON ?= python3.11
VENV   := $(CURDIR)/.venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip

REQS_STAMP := $(VENV)/.stamp-requirements
TF2_STAMP  := $(VENV)/.stamp-tf2_msgs
PKG_STAMP  := $(VENV)/.stamp-package
PKG_FILES  := setup.py setup.cfg package.xml resource/bathy_fix \
              $(shell find bathy_fix config maps launch -type f ! -name '*.pyc' \
                      ! -path '*/__pycache__/*' 2>/dev/null)

PYTEST_ARGS ?=

.PHONY: venv lint test demo bench clean distclean

venv: $(PKG_STAMP)

$(PY):
	$(PYTHON) -m venv $(VENV)

$(REQS_STAMP): requirements.txt | $(PY)
	$(PIP) install -r requirements.txt
	touch $@

# tf2_msgs (for /tf) is not a wheel: generate its message package from TFMessage.msg with
# the rosidl generators the wheels ship, compile it and install it into the venv (needs a C
# and a C++ compiler; the script skips the work when it is installed already).
$(TF2_STAMP): $(REQS_STAMP) tools/gen_tf2_msgs.py
	$(PY) tools/gen_tf2_msgs.py --prefix $(VENV)
	touch $@

$(PKG_STAMP): $(REQS_STAMP) $(TF2_STAMP) $(PKG_FILES)
	@# build/lib is setuptools' staging area: clear it so deleted modules are not re-shipped.
	rm -rf build/lib build/bdist.*
	$(PIP) install --quiet --no-deps --force-reinstall .
	$(PY) -m bathy_fix.cli.warmup
	touch $@

# The linter (ruff, pinned in requirements.txt; settings in ruff.toml): every finding fails.
lint: venv
	$(PY) -m ruff check .

# Lint first, then the suite.  ROS isolation: a random domain per run, discovery on this host
# only, ament index = venv.
test: venv lint
	@export ROS_DOMAIN_ID=$$(( RANDOM % 101 + 1 )) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
	        AMENT_PREFIX_PATH=$(VENV); \
	echo "make test: ROS_DOMAIN_ID=$$ROS_DOMAIN_ID ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST"; \
	rc=0; $(PY) -m pytest $(PYTEST_ARGS) || rc=$$?; \
	if [ $$rc -eq 5 ]; then \
	    echo "make test: FAILED - pytest collected no tests (exit 5); check test/ and testpaths" >&2; \
	    exit 1; \
	fi; \
	exit $$rc

# Offline demo: replay the shipped bag when there is one, else the ray-cast demo.
demo: venv
	@export ROS_DOMAIN_ID=$$(( RANDOM % 101 + 1 )) ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST \
	        AMENT_PREFIX_PATH=$(VENV); \
	if [ -d bags/demo ]; then \
	    $(PY) -m bathy_fix replay bags/demo --out demo_out; \
	else \
	    echo "make demo: bags/demo not found; running the ray-cast demo"; \
	    $(PY) -m bathy_fix raycast-demo; \
	fi

bench: venv
	@shopt -s nullglob; files=(bench/*.py); \
	if [ $${#files[@]} -eq 0 ]; then echo "make bench: no bench/*.py yet"; exit 0; fi; \
	for f in "$${files[@]}"; do echo "== $$f"; $(PY) "$$f"; done

# Build artefacts only; `distclean` also removes the venv (a rebuild downloads the wheels).
clean:
	rm -rf build install log demo_out *.egg-info .pytest_cache .hypothesis
	find . -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf $(VENV)
