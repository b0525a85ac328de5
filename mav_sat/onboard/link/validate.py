"""Validation of every message from the autopilot link where it enters (pure functions).

:func:`check_message` says why a message must be dropped ("" to accept): wrong source system
or component, non-finite or absurd fields, a position without a fix. The link counts drops by
reason and never acts on them.

Imports: ``mav_sat.onboard.ranging`` (the sensor's component id) only.
"""

from __future__ import annotations

import math
from typing import Any

from mav_sat.onboard.ranging import RANGING_COMPONENT_ID

__all__ = ["check_message", "finite", "WORLD_COMPONENT_ID", "AUTOPILOT_COMPONENT_ID"]

#: Component of the sitl's world (EP_START / EP_END): MAV_COMP_ID_ONBOARD_COMPUTER.
WORLD_COMPONENT_ID = 191
AUTOPILOT_COMPONENT_ID = 1
#: HEARTBEAT types that are not a vehicle's autopilot: GCS, antenna tracker, companion.
NOT_AUTOPILOT_TYPES = (5, 6, 18)
MAV_AUTOPILOT_INVALID = 8
#: Largest plausible local position (m) and speed (m/s): beyond is garbage.
MAX_ABS_POS_M = 1.0e5
MAX_ABS_VEL_M_S = 200.0


def finite(*vals: Any) -> bool:
    try:
        return all(math.isfinite(float(v)) for v in vals)
    except (TypeError, ValueError, OverflowError):
        return False


def check_message(msg: Any, state: Any) -> str:
    """Why ``msg`` (anything with pymavlink-like attributes) must be dropped, or "" to accept;
    ``state`` is the link's :class:`~mav_sat.onboard.link.base.VehicleState` (its ``sysid``).

    Only messages from the vehicle's own system are accepted (with ``state.sysid`` 0, only an
    autopilot HEARTBEAT until one fixes it); the ranging sensor's OBSTACLE_DISTANCE only from
    component 158, announcements only from the world's component. Time stamps, positions and
    velocities must be finite and plausible; a GLOBAL_POSITION_INT at (0, 0) is "no fix yet"
    (ArduPilot sends it before its EKF has an origin).
    """
    mtype = msg.get_type()
    if mtype == "BAD_DATA":
        return "bad_data"
    comp = msg.get_srcComponent()
    if state.sysid == 0:
        if (mtype == "HEARTBEAT" and comp == AUTOPILOT_COMPONENT_ID and msg.type not in NOT_AUTOPILOT_TYPES
                and msg.autopilot != MAV_AUTOPILOT_INVALID and 1 <= msg.get_srcSystem() <= 255):
            return ""
        return "before_heartbeat"
    if msg.get_srcSystem() != state.sysid:
        return "wrong_sysid"
    if mtype == "OBSTACLE_DISTANCE":
        if comp != RANGING_COMPONENT_ID:
            return "wrong_compid"
        return "" if finite(msg.time_usec) and 0 <= msg.time_usec < 2 ** 63 else "bad_time"
    if mtype == "NAMED_VALUE_INT":
        if comp != WORLD_COMPONENT_ID:
            return "wrong_compid"
        return "" if finite(msg.time_boot_ms, msg.value) else "non_finite"
    if comp != AUTOPILOT_COMPONENT_ID:
        return "wrong_compid"
    if mtype == "LOCAL_POSITION_NED":
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if not finite(*vals):
            return "non_finite"
        if max(abs(msg.x), abs(msg.y), abs(msg.z)) > MAX_ABS_POS_M or max(
                abs(msg.vx), abs(msg.vy), abs(msg.vz)) > MAX_ABS_VEL_M_S:
            return "absurd"
    elif mtype in ("GLOBAL_POSITION_INT", "HOME_POSITION", "GPS_GLOBAL_ORIGIN"):
        lat, lon = (msg.lat, msg.lon) if mtype == "GLOBAL_POSITION_INT" else (msg.latitude, msg.longitude)
        if not (-90e7 <= lat <= 90e7 and -180e7 <= lon <= 180e7):
            return "absurd"
        if lat == 0 and lon == 0:
            return "no_fix"
    elif mtype == "ATTITUDE":
        if not finite(msg.yaw) or abs(msg.yaw) > 7.0:
            return "non_finite"
    return ""
