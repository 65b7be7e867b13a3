# dmzoo: the two commands a user needs are `make quickstart` and `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed

.PHONY: venv quickstart test bench clean

$(STAMP): pyproject.toml Makefile
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	# CPU build of torch first, so no dependency pulls a multi-GB CUDA build.
	$(PIP) install -q torch==2.13.0
	$(PIP) install -q -e ".[sim,robomimic,dev]"
	# robosuite's mink pin forces numpy<2 and is only imported for GR1 whole-body IK.
	$(PIP) install -q --no-deps robosuite==1.5.2
	touch $(STAMP)

venv: $(STAMP)

quickstart: $(STAMP)
	$(PY) scripts/quickstart.py

test: $(STAMP)
	MUJOCO_GL=egl $(PY) -m pytest -q -x --timeout=600 tests

bench: $(STAMP)
	$(PY) scripts/bench/sampling_overhead.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
