"""A ranging scan's time and pose on the controller's timeline, whichever link it came on.

The controller's timeline is the autopilot's clock (``VehicleState.time_s`` of the autopilot
link): decisions are taken on it and the pose history (GLOBAL_POSITION_INT + ATTITUDE) is kept
on it. A scan (OBSTACLE_DISTANCE) says when it was taken in ``time_usec``, in one of three
clocks, and :class:`ScanClock` maps each onto the autopilot's:

* **UNIX time** (``time_usec >= UNIX_USEC_MIN``, 2001-09-09; ArduPilot reads the field so):
  through the autopilot's own UNIX time (SYSTEM_TIME), else a TIMESYNC round trip
  (:meth:`VehicleState.unix_to_boot_s`); lacking both, this computer's UNIX clock at the
  autopilot's latest time (``scan_time_by_local_clock``: correct when the companion's clock is
  synchronised, as it must be for the team start anyway).
* **The autopilot's boot clock** (``clock = "autopilot"``, the default: a sensor wired to the
  autopilot and forwarded by it, or the sitl's world, which stamps with the autopilot's time):
  taken as it is.
* **The sensor's own boot clock** (``clock = "sensor"``: a LiDAR on its own link that counts
  from its own power-up): ``t = stamp + offset``, with the offset the smallest ``arrival -
  stamp`` over the last ``OFFSET_WINDOW`` scans (``arrival`` = the autopilot's time when the
  scan was read). The smallest is the scan that travelled fastest, so a delayed scan does
  not move the offset; what is left is that fastest latency, by which mapped scans read
  late. A stamp that goes back by more than ``SENSOR_REBOOT_S`` (the sensor rebooted)
  starts the window over.

The pose at the mapped time comes from the autopilot link's pose history, and a BODY_FRD scan
is rotated by the yaw of that pose, so a scan on a separate link gets exactly the mapping of one
on the autopilot link.

Imports: the standard library and ``mav_sat.onboard.link.state`` only.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from mav_sat.onboard.link.state import UNIX_USEC_MIN, VehicleState

__all__ = ["CLOCKS", "OFFSET_WINDOW", "SENSOR_REBOOT_S", "ScanClock"]

CLOCKS = ("autopilot", "sensor")
#: Scans over which the sensor clock's offset is the smallest arrival - stamp.
OFFSET_WINDOW = 100
#: A sensor stamp this far (s) behind the previous one is a reboot of the sensor.
SENSOR_REBOOT_S = 1.0


@dataclass
class ScanClock:
    """Maps ``time_usec`` onto the autopilot clock of ``autopilot`` (module docstring).

    Attributes:
        autopilot: the autopilot link's state (clock, UNIX mapping, pose history).
        clock: what a boot-clock stamp counts from: "autopilot" or "sensor".
        unix_now: this computer's UNIX clock (s), replaceable in tests.
    """

    autopilot: VehicleState
    clock: str = "autopilot"
    unix_now: Callable[[], float] = time.time
    _samples: deque[float] = field(default_factory=lambda: deque(maxlen=OFFSET_WINDOW))
    _last_stamp_s: float | None = None

    def __post_init__(self) -> None:
        if self.clock not in CLOCKS:
            raise ValueError(f"ranging clock must be one of {CLOCKS}, got {self.clock!r}")

    def map(self, time_usec: int) -> tuple[float | None, str]:
        """``(autopilot time of the scan (s) or None, how)``: how is ``unix``, ``unix_local``,
        ``autopilot``, ``sensor``, or why it could not be mapped (``no_autopilot_time``)."""
        s = self.autopilot
        now = s.time_s
        if time_usec >= UNIX_USEC_MIN:
            t = s.unix_to_boot_s(time_usec / 1e6)
            if t is not None:
                return t, "unix"
            if now is None:
                return None, "no_autopilot_time"
            return now + (time_usec / 1e6 - self.unix_now()), "unix_local"
        stamp = time_usec / 1e6
        if self.clock == "autopilot":
            return stamp, "autopilot"
        if now is None:
            return None, "no_autopilot_time"
        if self._last_stamp_s is not None and stamp < self._last_stamp_s - SENSOR_REBOOT_S:
            self._samples.clear()
        self._last_stamp_s = stamp
        self._samples.append(now - stamp)
        return stamp + min(self._samples), "sensor"

    @property
    def offset_s(self) -> float | None:
        """The sensor clock's current offset onto the autopilot's (s), or None."""
        return min(self._samples) if self._samples else None

    def pose_at(self, t_s: float) -> tuple[float, float, float, float] | None:
        """The vehicle's ``(lat_deg, lon_deg, rel_alt_m, yaw_rad)`` at ``t_s`` (autopilot s)."""
        return self.autopilot.pose_at(t_s)

    def yaw_at(self, t_s: float) -> float | None:
        """The heading (rad, clockwise from north) at ``t_s``: the pose's, else the latest."""
        pose = self.pose_at(t_s)
        if pose is not None:
            return pose[3]
        y = self.autopilot.yaw_rad
        return None if y is None or not math.isfinite(y) else y
