"""``python tools/plot_beyond.py``: :func:`mav_sat.experiments.studies.beyond.plot_main`
(``--help`` says what it does)."""

from mav_sat.errors import run_command
from mav_sat.experiments.studies.beyond import plot_main as main

if __name__ == "__main__":
    raise SystemExit(run_command("tools/plot_beyond.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
