"""``python tools/bench_decision_hook.py``: :func:`mav_sat.bench.decision_hook.main` (``--help`` says what it does)."""

from mav_sat.bench.decision_hook import main
from mav_sat.errors import run_command

if __name__ == "__main__":
    raise SystemExit(run_command("tools/bench_decision_hook.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
