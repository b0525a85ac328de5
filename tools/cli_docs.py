"""``python tools/cli_docs.py``: :func:`mav_sat.devtools.cli_docs.main` (``--help`` says what it does)."""

from mav_sat.devtools.cli_docs import main
from mav_sat.errors import run_command

if __name__ == "__main__":
    raise SystemExit(run_command("tools/cli_docs.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
