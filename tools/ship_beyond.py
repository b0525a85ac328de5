"""``python tools/ship_beyond.py``: :func:`mav_sat.experiments.studies.beyond.ship_main`
(``--help`` says what it does)."""

from mav_sat.errors import run_command
from mav_sat.experiments.studies.beyond import ship_main as main

if __name__ == "__main__":
    raise SystemExit(run_command("tools/ship_beyond.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
