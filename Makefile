# The README's two commands: `make evaluate` (main job) and `make test` (tests).
# Each creates .venv and installs the project on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PYTEST_WORKERS ?= 2

.PHONY: setup test evaluate benchmark nav-demo clean

setup: $(STAMP)

$(STAMP): setup.cfg pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e ".[dev]"
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -n $(PYTEST_WORKERS)

# The main job: the seed's greedy task manager, the rules-aware heuristic and the shipped
# PPO agent on the full stack, 20 paired seeds, against the greedy opponent.
evaluate: $(STAMP)
	$(PY) -m evaluate --policies greedy heuristic ppo:models/ppo_fast.zip --env EurobotMission-v0 \
		--episodes 20 --seed 1000 --opponent greedy --out reports/main

# Every benchmark of the project, one table (add --update-readme to refresh the README).
benchmark: $(STAMP)
	$(PY) -m evaluate.benchmark

# Planning-and-control demo on the table (PNG in reports/nav_demo).
nav-demo: $(STAMP)
	$(PY) -m evaluate.nav_demo --out reports/nav_demo

clean:
	rm -rf $(VENV) build *.egg-info reports
