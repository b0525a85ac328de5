"""Simulated time: integer physics ticks, paced against the wall clock.

Simulated time is ``tick * dt_s``; it runs ``speedup`` times faster than wall time (0: as
fast as possible). Every MAVLink time field the sitl sends is simulated time. Counting whole
ticks keeps step boundaries exact (no floating-point drift over long runs).

Imports: the standard library only.
"""

from __future__ import annotations

import math
import time


class SimClock:
    """Fixed-step simulated clock.

    Args:
        dt_s: Physics step (simulated seconds).
        speedup: Simulated seconds per wall second; 0 or inf means unpaced.
    """

    def __init__(self, dt_s: float, speedup: float) -> None:
        self.dt_s = float(dt_s)
        self.speedup = math.inf if speedup == 0 else float(speedup)
        self.tick = 0
        self.start_wall_s = time.monotonic()
        self.boot_unix_s = time.time()

    @property
    def unix_s(self) -> float:
        """The vehicle's UNIX time (s): the wall clock's at boot plus simulated time since (a
        sped-up vehicle's GPS clock runs sped up too), for SYSTEM_TIME.time_unix_usec."""
        return self.boot_unix_s + self.tick * self.dt_s

    def unix_at(self, sim_s: float) -> float:
        """The vehicles' UNIX time (s) at simulated time ``sim_s`` (the team start command's
        clock): here the sped-up UNIX clock of :attr:`unix_s`."""
        return self.boot_unix_s + sim_s

    @property
    def now_s(self) -> float:
        """Simulated time since boot (s)."""
        return self.tick * self.dt_s

    @property
    def boot_ms(self) -> int:
        """Simulated time since boot (ms), for ``time_boot_ms`` fields."""
        return int(round(self.tick * self.dt_s * 1000.0))

    @property
    def usec(self) -> int:
        """Simulated time since boot (µs), for ``time_usec`` fields."""
        return int(round(self.tick * self.dt_s * 1e6))

    def ticks_for(self, seconds: float) -> int:
        """Number of whole ticks in ``seconds`` (rounded to the nearest tick, at least 1)."""
        return max(1, int(round(seconds / self.dt_s)))

    def wall_elapsed_s(self) -> float:
        return time.monotonic() - self.start_wall_s

    def due_tick(self) -> int:
        """The tick simulated time should have reached by now (wall clock times speedup)."""
        if math.isinf(self.speedup):
            return self.tick + 1
        return int((time.monotonic() - self.start_wall_s) * self.speedup / self.dt_s)

    def wall_time_of_tick(self, tick: int) -> float:
        """Monotonic wall time at which ``tick`` is due."""
        if math.isinf(self.speedup):
            return self.start_wall_s
        return self.start_wall_s + tick * self.dt_s / self.speedup

    def achieved_rtf(self) -> float:
        """Simulated seconds per wall second achieved so far."""
        wall = self.wall_elapsed_s()
        return self.now_s / wall if wall > 0 else 0.0
