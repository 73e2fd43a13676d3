# The README's two commands: `make evaluate` (main job) and `make test` (tests).
# Each creates .venv and installs the project on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PYTEST_WORKERS ?= 2

.PHONY: setup test evaluate benchmark clean

setup: $(STAMP)

$(STAMP): setup.cfg pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -n $(PYTEST_WORKERS)

evaluate: $(STAMP)
	$(PY) -m evaluate.nav_demo --out reports/nav_demo

benchmark: $(STAMP)
	$(PY) -m benchmarks.bench_planning
	$(PY) -m benchmarks.bench_control

clean:
	rm -rf $(VENV) build *.egg-info reports
