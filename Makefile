# The README's two commands: `make evaluate` (main job) and `make test` (tests).
# Each creates .venv and installs the project on first use.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
PYTEST_WORKERS ?= 2
# the Ray scale-out install (the `scale` extra: ray[rllib], which pins its own gymnasium) lives apart
SCALE_VENV := .venv-scale
SCALE_PY := $(SCALE_VENV)/bin/python
SCALE_STAMP := $(SCALE_VENV)/.installed-stamp

.PHONY: setup test setup-scale test-scale evaluate benchmark nav-demo clean

setup: $(STAMP)

$(STAMP): setup.cfg pyproject.toml constraints.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -c constraints.txt -e ".[dev,onnx,ros,multi]"
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -n $(PYTEST_WORKERS)

setup-scale: $(SCALE_STAMP)

$(SCALE_STAMP): setup.cfg pyproject.toml constraints-scale.txt
	test -x $(SCALE_PY) || $(PYTHON) -m venv $(SCALE_VENV)
	$(SCALE_PY) -m pip install --quiet --upgrade pip
	$(SCALE_PY) -m pip install --quiet -c constraints-scale.txt -e ".[dev,scale,onnx]"
	touch $(SCALE_STAMP)

# The whole suite again with the scale extra (RLlib's gymnasium), the Ray tests included:
# they share one local Ray instance, so they stay on one worker (--dist loadgroup).
test-scale: $(SCALE_STAMP)
	EUROBOT_REQUIRE_RAY=1 $(SCALE_PY) -m pytest -q -n $(PYTEST_WORKERS) --dist loadgroup

# The main job: the seed's greedy task manager, the rules-aware heuristic, the option-search planner and the shipped
# learned selector (ppo_slot: the planner imitated by the slot network) on the full stack, 20 paired seeds, against
# the greedy opponent.
evaluate: $(STAMP)
	$(PY) -m evaluate --policies greedy heuristic planner ppo:ppo_slot --env EurobotMission-v0 \
		--episodes 20 --seed 1000 --opponent greedy --out reports/main --overwrite

# Every benchmark of the project, one table (add --update-readme to refresh the README).
benchmark: $(STAMP)
	$(PY) -m evaluate.benchmark

# Planning-and-control demo on the table (PNG in reports/nav_demo).
nav-demo: $(STAMP)
	$(PY) -m evaluate.nav_demo --out reports/nav_demo

clean:
	rm -rf $(VENV) $(SCALE_VENV) build *.egg-info reports
