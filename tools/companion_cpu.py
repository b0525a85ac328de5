"""``python tools/companion_cpu.py``: :func:`mav_sat.bench.companion_cpu.main` (``--help`` says what it does)."""

from mav_sat.bench.companion_cpu import main

if __name__ == "__main__":
    raise SystemExit(main())
