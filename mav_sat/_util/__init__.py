"""Private helpers shared by every part: CLI options generated from config dataclasses
(``cli_options``), atomic file writes (``fileio``), the checks behind every config and the
latitude/longitude bounds (``validate``) and the optional numba switch (``jit``).

Standard library (and numpy / numba where the helper is about them) only: ``mav_sat.learning``,
``mav_sat.onboard`` and ``sitl`` all import from here, so nothing here imports any of them."""
