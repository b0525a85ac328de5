"""``python tools/search_ceiling.py``: :func:`mav_sat.experiments.studies.search_ceiling.main`
(``--help`` says what it does)."""

from mav_sat.errors import run_command
from mav_sat.experiments.studies.search_ceiling import main

if __name__ == "__main__":
    raise SystemExit(run_command("tools/search_ceiling.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
