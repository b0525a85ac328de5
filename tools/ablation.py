"""``python tools/ablation.py``: :func:`mav_sat.experiments.studies.ablation.main` (``--help`` says what it does)."""

from mav_sat.errors import run_command
from mav_sat.experiments.studies.ablation import main

if __name__ == "__main__":
    raise SystemExit(run_command("tools/ablation.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
