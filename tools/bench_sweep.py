"""``python tools/bench_sweep.py``: :func:`mav_sat.bench.sweep.main` (``--help`` says what it does)."""

from mav_sat.bench.sweep import main
from mav_sat.errors import run_command

if __name__ == "__main__":
    raise SystemExit(run_command("tools/bench_sweep.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
