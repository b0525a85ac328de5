"""``python tools/bench_load.py``: :func:`mav_sat.bench.load.main` (``--help`` says what it does)."""

from mav_sat.bench.load import main
from mav_sat.errors import run_command

if __name__ == "__main__":
    raise SystemExit(run_command("tools/bench_load.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
