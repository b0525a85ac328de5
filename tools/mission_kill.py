"""``python tools/mission_kill.py``: :func:`mav_sat.experiments.studies.mission_kill.main`
(``--help`` says what it does)."""

from mav_sat.experiments.studies.mission_kill import main

if __name__ == "__main__":
    raise SystemExit(main())
