"""The end of a flight: fly home at the flight altitude, land, wait (bounded) for touchdown.

Home is the area placement's ``home_area_m`` (area frame, m). The flight home takes at most
``min(20 s, timeout_s)`` of wall time (arrived within 0.5 m); then LAND is repeated every
second until the autopilot reports touchdown, and the wait ends when the vehicle disarms
(autopilots disarm a few seconds after touchdown), 5 s after the touchdown if it does not,
when the link falls silent, or after ``timeout_s``: the autopilot then finishes on its own.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING

from mav_sat.onboard.controller.phase import Phase

if TYPE_CHECKING:
    from mav_sat.onboard.controller.loop import FlightController

log = logging.getLogger(__name__)

__all__ = ["return_and_land"]

#: Wall time the flight home may take at most (s).
RETURN_TIMEOUT_S = 20.0
#: Home reached when within this horizontally (m).
HOME_TOL_M = 0.5
#: MAV_LANDED_STATE_ON_GROUND.
LANDED_STATE_ON_GROUND = 1
#: Wall time after touchdown to wait for the disarm (s).
DISARM_WAIT_S = 5.0


def return_and_land(ctl: FlightController, timeout_s: float = 60.0) -> None:
    """Fly home at the flight altitude, land, wait (bounded) for the touchdown."""
    log.info("vehicle %d: returning and landing (%s)", ctl.cfg.sysid,
             ctl.stop_requested or ("all episodes done" if ctl.all_done else "steps reached"))
    ctl.phase = Phase.RETURNING
    assert ctl.placement is not None
    hx, hy = ctl.placement.home_area_m
    ctl.setpoints.set(hx, hy)
    deadline = time.monotonic() + min(RETURN_TIMEOUT_S, timeout_s)
    while time.monotonic() < deadline:
        ctl.pump(0.02)
        ctl.setpoints.stream(ctl.io.ap_now())
        here = ctl.own_area()
        if here is not None and math.hypot(here[0] - hx, here[1] - hy) < HOME_TOL_M:
            break
    deadline = time.monotonic() + timeout_s
    next_cmd = 0.0
    touchdown_wall: float | None = None
    while time.monotonic() < deadline:
        s = ctl.link.state
        if time.monotonic() >= next_cmd and touchdown_wall is None:
            ctl.link.land()
            next_cmd = time.monotonic() + 1.0
        ctl.pump(0.05)
        if s.landed_state == LANDED_STATE_ON_GROUND and touchdown_wall is None:
            touchdown_wall = time.monotonic()
        # done when disarmed (autopilots disarm a few seconds after touchdown), or a while
        # after the touchdown if this one does not
        if not s.armed or (touchdown_wall is not None and time.monotonic() - touchdown_wall > DISARM_WAIT_S):
            log.info("vehicle %d: landed (armed %s, landed state %d)", ctl.cfg.sysid, s.armed, s.landed_state)
            break
        if time.monotonic() - ctl.io.last_rx_wall_s > max(3.0, ctl.cfg.heartbeat_timeout_wall_s):
            log.warning("vehicle %d: link silent while landing; leaving it to the autopilot", ctl.cfg.sysid)
            break
    else:
        log.warning("vehicle %d: not landed after %.0f s; leaving it to the autopilot", ctl.cfg.sysid, timeout_s)
    ctl.phase = Phase.DONE
