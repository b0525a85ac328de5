"""Watching the flight mode: a mode the controller did not command means someone else has the vehicle.

Pilots (a mode switch on the transmitter, a ground station) and the autopilot's own failsafes
(offboard loss, geofence, battery, RC loss) change the mode. A controller that then goes on
sending setpoints, or re-arms and takes off, fights them. So the controller says which modes
it expects (:meth:`ModeWatch.expect`, each time it commands one) and every HEARTBEAT is
checked (:meth:`ModeWatch.check`): an armed vehicle in any other mode, reported by a HEARTBEAT
that came at least ``grace_s`` after the command, is an uncommanded change. The controller then
stops commanding, says so, and exits non-zero (``controller.loop``).

Expected modes (HEARTBEAT custom_mode, :mod:`mav_sat.onboard.link.modes`):

===============  ==========================  ===========================
what we did      PX4                         ArduCopter
===============  ==========================  ===========================
take off         TAKEOFF, HOLD               GUIDED
offboard         OFFBOARD                    GUIDED
failsafe / end   RTL, LAND (as commanded)    RTL, LAND (as commanded)
===============  ==========================  ===========================

Pure logic, no I/O; standard library and ``mav_sat.onboard.link.modes`` only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Final, Literal

from mav_sat.onboard.link.modes import (
    APM_GUIDED,
    APM_LAND,
    APM_RTL,
    ARDUPILOT,
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_RTL,
    PX4_TAKEOFF,
    mode_name,
)

__all__ = ["ModeWatch", "Commanded", "TAKEOFF", "OFFBOARD", "RTL", "LAND", "expected_modes"]

#: What the controller commanded (keys of :func:`expected_modes`).
Commanded = Literal["takeoff", "offboard", "rtl", "land"]
TAKEOFF: Final = "takeoff"
OFFBOARD: Final = "offboard"
RTL: Final = "rtl"
LAND: Final = "land"
_MODES: dict[str, dict[str, tuple[int, ...]]] = {
    "px4": {TAKEOFF: (PX4_TAKEOFF, PX4_HOLD), OFFBOARD: (PX4_OFFBOARD,), RTL: (PX4_RTL, PX4_LAND),
            LAND: (PX4_LAND,)},
    ARDUPILOT: {TAKEOFF: (APM_GUIDED,), OFFBOARD: (APM_GUIDED,), RTL: (APM_RTL, APM_LAND), LAND: (APM_LAND,)},
}


def expected_modes(flavour: str | None, what: str) -> frozenset[int]:
    """The custom_mode values an autopilot of ``flavour`` reports after the command ``what``
    (a :data:`Commanded`)."""
    return frozenset(_MODES[ARDUPILOT if flavour == ARDUPILOT else "px4"][what])


@dataclass
class ModeWatch:
    """Attributes:
        grace_s: a HEARTBEAT this soon after a command (wall s) may still show the old mode.
        what: the last command, or "" (nothing to watch: on the ground, or not in control).
        modes: the modes it allows.
        since_wall_s: when it was given (``time.monotonic()``).
        changed_to: the uncommanded mode, once one was seen ("" before).
    """

    grace_s: float = 1.5
    what: str = ""
    modes: frozenset[int] = field(default_factory=frozenset)
    since_wall_s: float = math.inf
    changed_to: str = ""

    def expect(self, flavour: str | None, what: str, wall_s: float, also: str = "") -> None:
        """The controller just commanded ``what`` (TAKEOFF, OFFBOARD, RTL, LAND); ``also``: a
        second one requested and not yet answered (its modes are allowed too meanwhile)."""
        modes = expected_modes(flavour, what) | (expected_modes(flavour, also) if also else frozenset())
        self.what, self.modes, self.since_wall_s = (f"{what} / {also}" if also else what), modes, wall_s

    def expect_also(self, flavour: str | None, what: str, wall_s: float) -> None:
        """``what`` was requested and is not yet answered: its modes are allowed beside the ones
        watched already (a request unacknowledged for a while must not read as a pilot's change)."""
        if not self.modes:
            self.expect(flavour, what, wall_s)
            return
        self.what, self.modes = f"{self.what} / {what}", self.modes | expected_modes(flavour, what)
        self.since_wall_s = wall_s

    def stop(self) -> None:
        """Nothing to watch any more (landed, or the vehicle was left to someone else)."""
        self.what, self.modes, self.since_wall_s = "", frozenset(), math.inf

    def check(self, flavour: str | None, armed: bool, custom_mode: int, heartbeat_wall_s: float | None) -> str:
        """"" while the mode is one we commanded (or nothing is watched, or the vehicle is
        disarmed, or the HEARTBEAT predates the command's grace); otherwise a sentence
        saying what happened (kept in ``changed_to``)."""
        if (not self.modes or not armed or heartbeat_wall_s is None
                or heartbeat_wall_s < self.since_wall_s + self.grace_s or custom_mode in self.modes):
            return ""
        want = "/".join(mode_name(flavour, m) for m in sorted(self.modes))
        self.changed_to = mode_name(flavour, custom_mode)
        return (f"flight mode changed to {self.changed_to} without our command (expected {want} after "
                f"{self.what}): a pilot or the autopilot's failsafe has the vehicle")
