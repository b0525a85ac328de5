# Set-up and the two entry points of the README. Each target creates .venv and installs the
# project with every extra the first time (or when pyproject.toml changes).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test test-slow test-full coverage lint bench clean-venv

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else "mav_sat needs Python >= 3.10")'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || { echo "python3 -m venv failed: on Debian, apt-get install python3-venv"; exit 1; }
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[all]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mav-sat demo

# The fast tier (README "Tests"): unit tests and one smoke test of each expensive path.
test: $(STAMP)
	$(PY) -m pytest -q --durations=15 --tier fast

# Only what the fast tier leaves out: real firmware, the Ray cluster, long missions, full budgets.
test-slow: $(STAMP)
	$(PY) -m pytest -q --durations=25 --tier slow

# Every tier.
test-full: $(STAMP)
	$(PY) -m pytest -q --durations=25 --tier full

# The fast tier under coverage.py (child processes too), then the check that every module of
# mav_sat/ and mav_sat/sitl/ had a line run by it (tools/coverage_check.py).
coverage: $(STAMP)
	rm -f .coverage .coverage.*
	COVERAGE_FILE=$(CURDIR)/.coverage $(PY) -m coverage run --rcfile=pyproject.toml -m pytest -q --tier fast
	COVERAGE_FILE=$(CURDIR)/.coverage $(PY) -m coverage combine -q --rcfile=pyproject.toml
	$(PY) tools/coverage_check.py

lint: $(STAMP)
	$(VENV)/bin/ruff check mav_sat tests tools
	$(VENV)/bin/mypy

bench: $(STAMP)
	for b in bench_train bench_optimal bench_latency bench_decision bench_sitl bench_sweep mission_check; do \
		$(PY) tools/$$b.py || exit 1; done
	$(PY) tools/readme_results.py

clean-venv:
	rm -rf $(VENV)
