"""``python tools/flightlog_screenshot.py``: :func:`mav_sat.devtools.flightlog_screenshot.main`
(``--help`` says what it does)."""

from mav_sat.devtools.flightlog_screenshot import main

if __name__ == "__main__":
    raise SystemExit(main())
