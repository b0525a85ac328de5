# Set-up and the two entry points of the README. Each target creates .venv and installs the
# project with every extra the first time (or when pyproject.toml changes).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow test-full coverage coverage-check lint bench clean-venv

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else "mav_sat needs Python >= 3.10")'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || { echo "python3 -m venv failed: on Debian, apt-get install python3-venv"; exit 1; }
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[all]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mav-sat demo

# With MAV_SAT_COVERAGE=1 (.ci/run sets it) a tier runs under coverage.py, child processes too
# ([tool.coverage.run] in pyproject.toml), into .coverage-fast.* / .coverage-slow.*: the same tests,
# measured, so that CI runs the fast tier once for both the README's command and the coverage check.
ifeq ($(MAV_SAT_COVERAGE),1)
PYTEST = COVERAGE_FILE=$(CURDIR)/.coverage-$(1) $(PY) -m coverage run --rcfile=pyproject.toml -m pytest
else
PYTEST = $(PY) -m pytest
endif

# The fast tier (README "Tests"): unit tests and one smoke test of each expensive path.
test: $(STAMP)
	$(call PYTEST,fast) -q --durations=15 --tier fast

# Only what the fast tier leaves out: real firmware, the Ray cluster, long missions, full budgets.
# Its tests mostly wait on real-time flights, so SLOW_WORKERS pytest-xdist workers run them side by
# side (loadgroup: the tests sharing a module's autopilot or cluster stay in one worker); each worker
# takes its own slice of MAV_SAT_FIRMWARE_INSTANCES (two PX4s cannot share a number on one host).
SLOW_WORKERS ?= 4
MAV_SAT_FIRMWARE_INSTANCES ?= 11,12,13,14,15,16,17,18
export MAV_SAT_FIRMWARE_INSTANCES
test-slow: $(STAMP)
	$(call PYTEST,slow) -q --durations=25 --tier slow -n $(SLOW_WORKERS) --dist loadgroup

# Every tier: the fast one, then the rest.
test-full: test test-slow

# The fast tier under coverage.py (child processes too), then the check that every module of
# mav_sat/ and mav_sat/sitl/ had a line run by it (tools/coverage_check.py). coverage-check alone
# checks the data of a `make test` run with MAV_SAT_COVERAGE=1 (.ci/run).
coverage: $(STAMP)
	rm -f .coverage-fast .coverage-fast.*
	$(MAKE) test MAV_SAT_COVERAGE=1
	$(MAKE) coverage-check

coverage-check: $(STAMP)
	COVERAGE_FILE=$(CURDIR)/.coverage-fast $(PY) -m coverage combine -q --rcfile=pyproject.toml
	$(PY) tools/coverage_check.py --data .coverage-fast

lint: $(STAMP)
	$(VENV)/bin/ruff check mav_sat tests tools
	$(VENV)/bin/mypy

bench: $(STAMP)
	for b in bench_train bench_optimal bench_latency bench_decision bench_sitl bench_sweep mission_check; do \
		$(PY) tools/$$b.py || exit 1; done
	$(PY) tools/readme_results.py

clean-venv:
	rm -rf $(VENV)
