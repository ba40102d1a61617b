# Two commands from nothing: `make test` and `make demo` (README.md).
# Both create .venv when it is missing and install the package (editable) into it.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-test
# DDS stays on loopback, in a domain of its own (DESIGN.md, "Running ROS 2 here").
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 57
export MPLBACKEND := Agg

.PHONY: test demo lint bench venv clean

venv: $(STAMP)

$(STAMP): setup.py setup.cfg pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q -e '.[test]'
	@touch $(STAMP)

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test: lint
	$(PY) -m pytest

demo: $(STAMP)
	$(VENV)/bin/stent-instantiation demo --out out

bench: $(STAMP)
	$(PY) bench/mesh_build.py
	$(PY) bench/detect.py
	$(PY) bench/pipeline_latency.py --frames 300

clean:
	rm -rf out build install log .pytest_cache .ruff_cache *.egg-info
