"""``python tools/reproduce.py``: ``mav-sat reproduce`` with the same options (:mod:`mav_sat.commands.reproduce`)."""

import sys

from mav_sat.cli import main

if __name__ == "__main__":
    raise SystemExit(main(["reproduce", *sys.argv[1:]]))
