"""What the controller does on each event of the failsafe state machine
(:class:`mav_sat.onboard.controller.failsafe.Failsafe`, pure logic; this module acts on it).

=========================  ==================================================================
event                      reaction
=========================  ==================================================================
``heartbeat_lost``         phase HOLD: stream the current position (remember the phase)
``link_recovered``         back to the start cell, or back on the lattice at the step under
                           way (the decisions missed meanwhile are gone)
``failsafe_rtl`` / _land   phase FAILSAFE: command RTL or LAND, repeated at most once a second
                           until a HEARTBEAT shows that mode (never blindly forever)
``resumed``                (``on_recovery = "resume"``) the same rule as at start
                           (``connect.take_control``, never re-arming): still armed, airborne
                           and in OFFBOARD / GUIDED, fly on; airborne in the failsafe's mode
                           (RTL, LAND: a mode the controller did not choose, the autopilot
                           flies it) or any other, wait for the operator to switch it back
                           (phase WAIT_HANDOVER), never commanding a mode; on the ground, or
                           if taking control fails, the vehicle is left to its failsafe:
                           phase DONE, exit non-zero
``recovered_staying_safe`` phase DONE: the vehicle is left to its failsafe (exit non-zero)
=========================  ==================================================================

Every event is logged, recorded (when recording) and counted in ``stats``.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING

from mav_sat.onboard.controller.connect import take_control
from mav_sat.onboard.controller.modewatch import LAND, RTL, expected_modes
from mav_sat.onboard.controller.phase import Phase
from mav_sat.onboard.link.base import LinkError

if TYPE_CHECKING:
    from mav_sat.onboard.controller.loop import FlightController

log = logging.getLogger(__name__)

__all__ = ["check_failsafe", "repeat_failsafe_command"]

#: Wall time between two repeats of the failsafe command (s).
FAILSAFE_REPEAT_WALL_S = 1.0


def check_failsafe(ctl: FlightController) -> None:
    """Advance the failsafe state machine and react to its event, if any."""
    wall = time.monotonic()
    ap_age, wall_age = ctl.link.heartbeat_age(wall)
    event = ctl.failsafe.update(ap_age, wall_age, wall - ctl.io.last_rx_wall_s, ctl.io.ap_now(), wall)
    if not event:
        return
    log.warning("vehicle %d: %s", ctl.cfg.sysid, event)
    if ctl.recorder is not None:
        t = ctl.io.ap_now()
        ctl.recorder.log_event("link" if event in ("heartbeat_lost", "link_recovered") else "failsafe", event,
                               t_s=t if math.isfinite(t) else None, agent_id=ctl.cfg.agent)
    ctl.stats[f"failsafe_{event}" if not event.startswith("failsafe") else event] += 1
    if event == "heartbeat_lost":
        _hold(ctl)
    elif event == "link_recovered":
        _recover(ctl)
    elif event.startswith("failsafe_"):
        ctl.phase = Phase.FAILSAFE
        ctl.failsafe_cmd_wall_s = -math.inf
        ctl.failsafe_sent_wall_s = -math.inf
        repeat_failsafe_command(ctl)
    elif event == "resumed":
        try:
            take_control(ctl, rearm=False)
        except LinkError as exc:
            log.warning("vehicle %d: could not take control again (%s); leaving it to its failsafe",
                        ctl.cfg.sysid, exc)
            ctl.end_with("failsafe: could not take control again")
    elif event == "recovered_staying_safe":
        ctl.end_with("failsafe: link back, vehicle left to its failsafe (on_recovery stay)")


def _hold(ctl: FlightController) -> None:
    ctl.phase_before_hold = ctl.phase
    ctl.phase = Phase.HOLD
    here = ctl.own_area()
    if here is not None:
        ctl.setpoints.set(here[0], here[1])


def _recover(ctl: FlightController) -> None:
    ctl.phase = Phase.TO_START if ctl.phase_before_hold != Phase.EPISODE else Phase.EPISODE
    if ctl.phase == Phase.TO_START:
        ctl.setpoints.set(*ctl.start_slot)
    else:  # back to the lattice, at the current step (the missed decisions are gone)
        ctl.clock.skip_to_now(ctl.io.ap_now())
        if ctl.lattice.cell is not None:
            ctl.setpoints.set(*ctl.lattice.cell)


def failsafe_confirmed(ctl: FlightController) -> bool:
    """A HEARTBEAT since the failsafe command shows its mode (RTL or LAND), or the vehicle
    disarmed: nothing more to send."""
    s = ctl.link.state
    what = RTL if ctl.cfg.failsafe == "rtl" else LAND
    fresh = s.heartbeat_wall_s is not None and s.heartbeat_wall_s > ctl.failsafe_sent_wall_s
    return fresh and (s.custom_mode in expected_modes(ctl.link.flavour, what) or not s.armed)


def repeat_failsafe_command(ctl: FlightController) -> None:
    """Command the configured failsafe (RTL or LAND), at most once a second of wall time, until
    a HEARTBEAT confirms it (the link may be gone: then it is repeated while none comes)."""
    wall = time.monotonic()
    if wall - ctl.failsafe_cmd_wall_s < FAILSAFE_REPEAT_WALL_S or (
            ctl.failsafe_sent_wall_s > -math.inf and failsafe_confirmed(ctl)):
        return
    ctl.failsafe_cmd_wall_s = wall
    if ctl.failsafe_sent_wall_s == -math.inf:
        ctl.failsafe_sent_wall_s = wall
    ctl.stats["failsafe_commands"] += 1
    ctl.setpoints.enabled = False  # the autopilot flies the failsafe: no setpoint may fight it
    if ctl.cfg.failsafe == "rtl":
        ctl.link.return_to_launch()
    else:
        ctl.link.land()
    ctl.modes.expect(ctl.link.flavour, RTL if ctl.cfg.failsafe == "rtl" else LAND, wall)
