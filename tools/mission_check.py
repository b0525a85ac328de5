"""``python tools/mission_check.py``: :func:`mav_sat.experiments.studies.mission_check.main`
(``--help`` says what it does)."""

from mav_sat.errors import run_command
from mav_sat.experiments.studies.mission_check import main

if __name__ == "__main__":
    raise SystemExit(run_command("tools/mission_check.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
