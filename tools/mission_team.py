"""``python tools/mission_team.py``: :func:`mav_sat.experiments.studies.mission_team.main`
(``--help`` says what it does)."""

from mav_sat.errors import run_command
from mav_sat.experiments.studies.mission_team import main, summary_lines  # noqa: F401 (render_results reads it)

if __name__ == "__main__":
    raise SystemExit(run_command("tools/mission_team.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
