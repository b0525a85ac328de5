"""``python tools/make_flightlog_samples.py``: :func:`mav_sat.devtools.flightlog_samples.main`
(``--help`` says what it does)."""

from mav_sat.devtools.flightlog_samples import main

if __name__ == "__main__":
    raise SystemExit(main())
