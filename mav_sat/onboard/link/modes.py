"""Flight modes of both autopilots: the HEARTBEAT custom_mode numbers and their names.

PX4: ``custom_mode = main << 16 | sub << 24`` (px4_custom_mode.h); ArduCopter: the Copter mode
number. The controller watches the mode in every HEARTBEAT: a mode it did not command (a
pilot, a failsafe) means it must stop commanding.

Imports: nothing.
"""

from __future__ import annotations

__all__ = ["PX4", "ARDUPILOT", "mode_name"]

PX4, ARDUPILOT = "px4", "ardupilot"

#: PX4 custom modes (main << 16 | sub << 24) and ArduCopter mode numbers.
PX4_OFFBOARD = 6 << 16
PX4_HOLD = (4 << 16) | (3 << 24)
PX4_RTL = (4 << 16) | (5 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
PX4_POSCTL = 3 << 16
PX4_TAKEOFF = (4 << 16) | (2 << 24)
PX4_LOITER = PX4_HOLD  # PX4's "Hold" is AUTO.LOITER
APM_STABILIZE, APM_GUIDED, APM_LOITER, APM_RTL, APM_LAND, APM_BRAKE = 0, 4, 5, 6, 9, 17
PX4_MODE_NAMES = {PX4_OFFBOARD: "OFFBOARD", PX4_HOLD: "HOLD", PX4_RTL: "RTL", PX4_LAND: "LAND",
                  PX4_POSCTL: "POSCTL", PX4_TAKEOFF: "TAKEOFF", (1 << 16): "MANUAL", (2 << 16): "ALTCTL",
                  (4 << 16) | (1 << 24): "READY", (4 << 16) | (4 << 24): "MISSION"}
APM_MODE_NAMES = {0: "STABILIZE", 2: "ALT_HOLD", 3: "AUTO", 4: "GUIDED", 5: "LOITER", 6: "RTL", 9: "LAND",
                  16: "POSHOLD", 17: "BRAKE", 21: "SMART_RTL"}


def mode_name(flavour: str | None, custom_mode: int) -> str:
    """Readable name of a HEARTBEAT custom_mode (the number itself when unknown)."""
    names = APM_MODE_NAMES if flavour == ARDUPILOT else PX4_MODE_NAMES
    return names.get(int(custom_mode), str(int(custom_mode)))
