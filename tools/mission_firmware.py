"""``python tools/mission_firmware.py``: :func:`mav_sat.experiments.studies.mission_firmware.main`
(``--help`` says what it does)."""

from mav_sat.errors import run_command
from mav_sat.experiments.studies.mission_firmware import main, summary_lines  # noqa: F401 (render_results reads it)

if __name__ == "__main__":
    raise SystemExit(run_command("tools/mission_firmware.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
