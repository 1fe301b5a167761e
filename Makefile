# SAC+HER on FetchReach: every stage of the study has a target here. `make help` lists them.
SHELL := /bin/bash
.DEFAULT_GOAL := help

PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed-stamp
KERNEL := sac-her
STUDY ?= full
JOBS ?= $(shell nproc 2>/dev/null || echo 2)
# pytest-xdist workers of `make test` (each test module runs whole on one worker: tests/conftest.py)
TEST_WORKERS ?= 2
# the variant of `make ablation` (no default: without it the command lists the variants and installs nothing)
NAME ?=
# DRY=1: `make study` / `make ablation` print what they would train and what is up to date, and stop
DRY ?=
DRY_ARG := $(if $(DRY),--dry-run,)
# FORCE=1: `make study` / `make ablation` / `make report` rebuild the ablation notebooks and the report even when their
# inputs match their locks (study/freshness.py); runs are never retrained by it
FORCE ?=
FORCE_ARG := $(if $(FORCE),--force,)
EXECUTOR ?= local
# runs per training job, updates in lockstep (empty: 15 with the local executor, 1 with ray); same files as alone
GROUP ?=
GROUP_ARG := $(if $(GROUP),--group $(GROUP),)

help: ## list the targets
	@grep -hE '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  \033[36m%-14s\033[0m %s\n", $$1, $$2}'
	@echo "  variables: STUDY=full|smoke (default full), JOBS=N (default: cores), GROUP=N runs per job (default 15; 1: alone), NAME=<variant> for ablation (required), DRY=1 (study, ablation: print the plan, train nothing), FORCE=1 (study, ablation, report: rebuild the notebooks and the report whatever their locks say), EXECUTOR=local|ray (ray: Ray tasks on RAY_ADDRESS or a local instance)"

# The venv is rebuilt from the lock file whenever the lock file or pyproject.toml changes.
# torch==2.13.0 goes first so that nothing can pull a CUDA build.
$(STAMP): requirements.lock pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check torch==2.13.0
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.lock
	$(PY) -m pip install -q --disable-pip-version-check --no-deps -e .
	$(PY) -m ipykernel install --sys-prefix --name $(KERNEL) --display-name "Python ($(KERNEL))" >/dev/null
	@touch $@

install: $(STAMP) ## create .venv from requirements.lock (done by every target that needs it)

# The benchmark's extra (Stable-Baselines3, pinned in requirements-bench.lock), installed with the main lock as
# constraints so that torch and the rest stay at their locked versions. Also what the sb3_core variant trains
# with (study/sb3.py): `make study` and `make ablation` install it so that the design trains whole, and
# `make test` so that the SB3 tests run (CI runs `make test`).
BENCH_STAMP := $(VENV)/.bench-stamp
$(BENCH_STAMP): $(STAMP) requirements-bench.lock
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -r requirements-bench.lock
	@touch $@

bench: $(BENCH_STAMP) ## the performance table, kept in bench/output/ (tens of minutes; BENCH_ARGS=...)
	$(PY) bench/bench.py --out bench/output $(BENCH_ARGS)

profile: $(STAMP) ## where the time goes: the lockstep update's operators, evaluation and env step (a minute)
	$(PY) bench/profiles.py

# The test extra (pytest-xdist, pinned in requirements-test.lock): `make test` runs the suite on TEST_WORKERS processes.
TEST_STAMP := $(VENV)/.test-stamp
$(TEST_STAMP): $(BENCH_STAMP) requirements-test.lock
	$(PY) -m pip install -q --disable-pip-version-check -c requirements.lock -r requirements-test.lock
	@touch $@

# Debian's chromium (and a font) for the browser check of the report's pages (tests/test_report_pages.py): `make test`
# installs it when it runs as root on a machine with apt-get and /usr/bin/chromium is missing (CI); anywhere else,
# or if the install fails, the check skips and says why.
CHROMIUM := /usr/bin/chromium
test: $(TEST_STAMP) ## run the test suite except the slow test on TEST_WORKERS processes (what CI runs; with the bench extra)
	@if [ ! -x $(CHROMIUM) ] && [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "installing chromium with apt-get (the report's browser check)"; \
	  { DEBIAN_FRONTEND=noninteractive apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq \
	    --no-install-recommends chromium fonts-dejavu-core; } >/dev/null 2>&1 \
	    || echo "chromium could not be installed: the browser check of tests/test_report_pages.py skips"; \
	fi
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadgroup

test-fast: $(STAMP) ## run the unit tier alone (under a minute; tiers: tests/conftest.py)
	$(PY) -m pytest -q -m unit

test-slow: $(STAMP) ## run the slow "it learns" test (core seed 42 reaches 0.9 within 500 episodes)
	$(PY) -m pytest -q -m slow

study: $(BENCH_STAMP) ## train every missing or stale run of the design (STUDY=full|smoke), then build the report (DRY=1: the plan only)
	$(PY) -m study study --design $(STUDY) --jobs $(JOBS) --executor $(EXECUTOR) $(GROUP_ARG) $(DRY_ARG) $(FORCE_ARG)

ablation: ## run one ablation notebook: NAME=<variant> (required) across the design's seeds, next to core
	@test -n "$(NAME)" || { echo "error: name the variant: make ablation NAME=<variant>, one of:" \
		$$(ls ablations/*.toml | sed 's|ablations/||; s|\.toml||' | tr '\n' ' ') >&2; exit 2; }
	@$(MAKE) --no-print-directory $(BENCH_STAMP)
	$(PY) -m study ablation $(NAME) --design $(STUDY) --jobs $(JOBS) --executor $(EXECUTOR) $(GROUP_ARG) $(DRY_ARG) $(FORCE_ARG)

report: $(STAMP) ## rebuild the report from the existing runs (no training; a stage runs only where its output is missing)
	$(PY) -m study stages --design $(STUDY)
	$(PY) -m study report --design $(STUDY) $(FORCE_ARG)

stages: $(STAMP) ## what the report reads besides the runs: fresh-goal re-evaluation, rollouts, reachability (incremental)
	$(PY) -m study stages --design $(STUDY)

lint: $(STAMP) ## ruff lint and format check
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .

format: $(STAMP) ## apply ruff format and autofixes
	$(PY) -m ruff format .
	$(PY) -m ruff check --fix .

clean-smoke: ## delete the smoke study's outputs (results-smoke/) and its checkpoints
	rm -rf results-smoke .cache/checkpoints/smoke

.PHONY: help install bench profile test test-fast test-slow study ablation report stages lint format clean-smoke
