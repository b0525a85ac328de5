# Set-up and the two entry points of the README. Each target creates .venv and installs the
# project with every extra the first time (or when pyproject.toml changes).
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed

.PHONY: demo test lint bench clean-venv

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 10) else "mav_sat needs Python >= 3.10")'
	@test -x $(PY) || $(PYTHON) -m venv $(VENV) || { echo "python3 -m venv failed: on Debian, apt-get install python3-venv"; exit 1; }
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[all]'
	@touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/mav-sat demo

test: $(STAMP)
	$(PY) -m pytest -q --durations=15

lint: $(STAMP)
	$(VENV)/bin/ruff check mav_sat sitl tests tools
	$(VENV)/bin/mypy

bench: $(STAMP)
	for b in bench_train bench_optimal bench_latency bench_decision bench_sitl bench_sweep mission_check; do \
		$(PY) tools/$$b.py || exit 1; done
	$(PY) tools/readme_results.py

clean-venv:
	rm -rf $(VENV)
