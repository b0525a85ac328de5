"""``python tools/render_results.py``: :func:`mav_sat.devtools.render_results.main` (``--help`` says what it does)."""

from mav_sat.devtools.render_results import main

if __name__ == "__main__":
    raise SystemExit(main())
