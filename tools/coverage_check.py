"""``python tools/coverage_check.py``: :func:`mav_sat.devtools.coverage_check.main` (``--help`` says what it does)."""

from mav_sat.devtools.coverage_check import main
from mav_sat.errors import run_command

if __name__ == "__main__":
    raise SystemExit(run_command("tools/coverage_check.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
