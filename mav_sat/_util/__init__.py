"""Private helpers shared by every part: CLI options generated from config dataclasses
(``cli_options``), atomic file writes (``fileio``) and the optional numba switch (``jit``)."""
