"""``python tools/screenshot.py``: :func:`mav_sat.devtools.screenshot.main` (``--help`` says what it does)."""

from mav_sat.devtools.screenshot import main
from mav_sat.errors import run_command

if __name__ == "__main__":
    raise SystemExit(run_command("tools/screenshot.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
