"""``python -m mav_sat.sitl.realworld``: see :mod:`mav_sat.sitl.realworld.cli`."""

import sys

from mav_sat.sitl.realworld.cli import main

if __name__ == "__main__":
    sys.exit(main())
