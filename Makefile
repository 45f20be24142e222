# rbench developer and CI entry points.  Every target creates/refreshes the virtual
# environment itself, so a fresh clone needs nothing but Python >= 3.11.
PYTHON ?= python3
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# default public data folder: ../shared/datasets next to the repository (override freely)
RBENCH_DATA_PATH ?= $(abspath ../shared/datasets)
export RBENCH_DATA_PATH

.PHONY: setup demo test test-fast clean

$(STAMP): pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,g2o]'
	touch $(STAMP)

setup: $(STAMP)  ## create/refresh the virtual environment

demo: $(STAMP)   ## the main job on the embedded default (no network, no ../shared)
	RBENCH_DATA_PATH= $(VENV)/bin/rbench datasets info sphere2500

test: $(STAMP)   ## the whole test suite (public datasets via RBENCH_DATA_PATH)
	$(PY) -m pytest -q

test-fast: $(STAMP)
	$(PY) -m pytest -q -m "not slow"

clean:
	rm -rf $(VENV) .pytest_cache .hypothesis build *.egg-info
