"""``python tools/readme_results.py``: :func:`mav_sat.devtools.readme_results.main` (``--help`` says what it does)."""

from mav_sat.devtools.readme_results import main
from mav_sat.errors import run_command

if __name__ == "__main__":
    raise SystemExit(run_command("tools/readme_results.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
