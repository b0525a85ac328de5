"""The heartbeat-loss part of the flight state machine: the check every airborne phase runs
(:func:`check_link`), and the handlers of HOLD and FAILSAFE (the rules: ``controller.failsafe``).

=========================  ==================================================================
event                      reaction
=========================  ==================================================================
``heartbeat_lost``         phase HOLD: stream the current position (the phase it interrupted
                           is kept as ``resume_phase``); in LANDING the autopilot lands
                           already: phase DONE, left to it
``link_recovered``         back to the interrupted phase: the start cell (from TO_START or
                           READY), the lattice at the step under way (EPISODE: the decisions
                           missed meanwhile are gone), the climb (bounded afresh), or the way
                           home (bounded afresh)
``failsafe_rtl`` / _land   phase FAILSAFE: command RTL or LAND, repeated at most once a second
                           until a HEARTBEAT shows that mode (never blindly forever)
``resumed``                (``on_recovery = "resume"``) the same rule as at start
                           (``connect.take_control``, never re-arming): still armed, airborne
                           and in OFFBOARD / GUIDED, fly on; airborne in the failsafe's mode
                           (RTL, LAND: a mode the controller did not choose, the autopilot
                           flies it) or any other, wait for the operator to switch it back
                           (phase WAIT_HANDOVER), never commanding a mode; on the ground, the
                           vehicle is left to its failsafe: phase DONE, exit non-zero
``recovered_staying_safe`` phase DONE: the vehicle is left to its failsafe (exit non-zero)
an exception               (while commanding an armed vehicle) phase EMERGENCY (:func:`emergency`):
                           RTL or LAND (``failsafe``) requested, acknowledged or repeated with
                           the confirmation field, again while unconfirmed, until COMMAND_ACK
                           ACCEPTED or a HEARTBEAT since shows the mode (or disarmed), for at most
                           ``EMERGENCY_CONFIRM_S``; then DONE and the exception goes on
=========================  ==================================================================

Every event is logged, recorded (when recording) and counted (``Failsafe.events``, ``stats``).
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
    from mav_sat.onboard.controller.context import FlightContext

log = logging.getLogger(__name__)

__all__ = ["EMERGENCY_CONFIRM_S", "check_link", "emergency", "failsafe", "hold", "link_lost",
           "repeat_failsafe_command"]

#: Wall time between two repeats of the failsafe command (s).
FAILSAFE_REPEAT_WALL_S = 1.0
#: The emergency RTL / LAND is requested until confirmed for at most this long (wall s).
EMERGENCY_CONFIRM_S = 5.0


def link_lost(ctx: FlightContext) -> bool:
    """The autopilot's heartbeat counts as lost now (``Failsafe.lost``)."""
    wall = time.monotonic()
    ap_age, wall_age = ctx.link.heartbeat_age(wall)
    return ctx.failsafe.lost(ap_age, wall_age, wall - ctx.io.last_rx_wall_s)


def _event(ctx: FlightContext, event: str) -> None:
    """Log, record and count a failsafe event."""
    log.warning("vehicle %d: %s", ctx.cfg.sysid, event)
    if ctx.recorder is not None:
        kind = "link" if event in ("heartbeat_lost", "link_recovered") else "failsafe"
        ctx.recorder.log_event(kind, event, t_s=ctx.ap_time_or_none(), agent_id=ctx.cfg.agent)
    ctx.failsafe.events[event] += 1
    ctx.stats[f"failsafe_{event}" if not event.startswith("failsafe") else event] += 1


def check_link(ctx: FlightContext) -> None:
    """The link check of every airborne phase, before its handler: a lost heartbeat starts the
    hold (LANDING: left to the autopilot), a hold past ``failsafe_delay_s`` becomes the failsafe,
    the link back ends either (the table above)."""
    lost = link_lost(ctx)
    if ctx.phase == Phase.HOLD:
        if not lost:
            _event(ctx, "link_recovered")
            ctx.link_lost = False
            _recover(ctx)
        elif ctx.failsafe.hold_over(ctx.data.since_ap_s, ctx.data.since_wall_s, ctx.io.ap_now(), time.monotonic()):
            _event(ctx, ctx.failsafe.event)
            ctx.transition(Phase.FAILSAFE, f"heartbeat lost for {ctx.failsafe.delay_s:g} s: "
                           f"{ctx.cfg.failsafe.upper()}")
            ctx.failsafe_cmd_wall_s = -math.inf
            ctx.failsafe_sent_wall_s = -math.inf
            repeat_failsafe_command(ctx)
        return
    if ctx.phase == Phase.FAILSAFE:
        if not lost:
            _resume(ctx)
        return
    if not lost:
        return
    _event(ctx, "heartbeat_lost")
    if ctx.phase == Phase.LANDING:  # LAND or RTL is commanded: the autopilot finishes on its own
        log.warning("vehicle %d: link silent while landing; leaving it to the autopilot", ctx.cfg.sysid)
        ctx.finish("link lost while landing: left to the autopilot")
        return
    ctx.link_lost = True
    ctx.resume_phase = ctx.phase
    ctx.transition(Phase.HOLD, f"heartbeat lost in {ctx.phase.value}")
    ctx.data.since_ap_s, ctx.data.since_wall_s = ctx.io.ap_now(), time.monotonic()
    here = ctx.own_area()
    if here is not None:
        ctx.setpoints.set(here[0], here[1])


def hold(ctx: FlightContext) -> None:
    """HOLD: stream the current position (the link check decides when it ends)."""
    ctx.setpoints.stream(ctx.io.ap_now())


def _recover(ctx: FlightContext) -> None:
    back = ctx.resume_phase
    if back in (Phase.TO_START, Phase.READY):
        ctx.transition(Phase.TO_START, "link back")
        ctx.setpoints.set(*ctx.slot)
    elif back == Phase.EPISODE:  # back to the lattice, at the current step (the missed decisions are gone)
        ctx.transition(Phase.EPISODE, "link back")
        ctx.clock.skip_to_now(ctx.io.ap_now())
        if ctx.lattice.cell is not None:
            ctx.setpoints.set(*ctx.lattice.cell)
    elif back == Phase.RETURNING:
        from mav_sat.onboard.controller.landing import continue_return

        ctx.transition(Phase.RETURNING, "link back")
        continue_return(ctx)
    else:  # the climb goes on, bounded afresh by takeoff_timeout_s
        ctx.transition(back, "link back")
        ctx.data.deadline_wall_s = time.monotonic() + ctx.cfg.takeoff_timeout_s


def _resume(ctx: FlightContext) -> None:
    """The link back after the failsafe: resume (never re-arming, never overriding the failsafe's
    mode) or, with ``on_recovery = "stay"``, leave the vehicle to it."""
    if ctx.failsafe.on_recovery != "resume":
        _event(ctx, "recovered_staying_safe")
        ctx.end_with("failsafe: link back, vehicle left to its failsafe (on_recovery stay)")
        return
    _event(ctx, "resumed")
    try:
        take_control(ctx, rearm=False)
    except LinkError as exc:
        log.warning("vehicle %d: could not take control again (%s); leaving it to its failsafe",
                    ctx.cfg.sysid, exc)
        ctx.end_with("failsafe: could not take control again")
        return
    ctx.link_lost = False


def failsafe(ctx: FlightContext) -> None:
    """FAILSAFE: the autopilot flies RTL or LAND; repeat the command until a HEARTBEAT shows it;
    a signal ends the controller (the autopilot goes on)."""
    if ctx.stop_requested:
        ctx.finish(f"{ctx.stop_requested}: the autopilot flies its failsafe")
        return
    repeat_failsafe_command(ctx)


def failsafe_confirmed(ctx: FlightContext) -> bool:
    """A HEARTBEAT since the failsafe command shows its mode (RTL or LAND), or the vehicle
    disarmed: nothing more to send."""
    s = ctx.link.state
    what = RTL if ctx.cfg.failsafe == "rtl" else LAND
    fresh = s.heartbeat_wall_s is not None and s.heartbeat_wall_s > ctx.failsafe_sent_wall_s
    return fresh and (s.custom_mode in expected_modes(ctx.link.flavour, what) or not s.armed)


def repeat_failsafe_command(ctx: FlightContext) -> None:
    """Command the configured failsafe (RTL or LAND), at most once a second of wall time, until
    a HEARTBEAT confirms it (the link may be gone: then it is repeated while none comes)."""
    wall = time.monotonic()
    if wall - ctx.failsafe_cmd_wall_s < FAILSAFE_REPEAT_WALL_S or (
            ctx.failsafe_sent_wall_s > -math.inf and failsafe_confirmed(ctx)):
        return
    ctx.failsafe_cmd_wall_s = wall
    if ctx.failsafe_sent_wall_s == -math.inf:
        ctx.failsafe_sent_wall_s = wall
    ctx.stats["failsafe_commands"] += 1
    ctx.setpoints.enabled = False  # the autopilot flies the failsafe: no setpoint may fight it
    if ctx.cfg.failsafe == "rtl":
        ctx.link.return_to_launch()
    else:
        ctx.link.land()
    ctx.modes.expect(ctx.link.flavour, RTL if ctx.cfg.failsafe == "rtl" else LAND, wall)


def emergency(ctx: FlightContext) -> None:
    """EMERGENCY, one tick: request the configured failsafe (RTL or LAND) and look at it; done
    (DONE) once the autopilot acknowledged it (COMMAND_ACK ACCEPTED) or a HEARTBEAT since the
    first request shows its mode or the vehicle disarmed, or after ``EMERGENCY_CONFIRM_S`` (the
    autopilot's own failsafe must then take over). A request refused or unanswered after its
    repeats is made again (the summary's ``emergency_commands`` counts the copies sent)."""
    d, s = ctx.data, ctx.link.state
    wall = time.monotonic()
    rtl = ctx.cfg.failsafe == "rtl"
    name = ctx.cfg.failsafe.upper()
    if d.stage == "":
        d.stage = "requested"
        d.since_wall_s, d.deadline_wall_s = wall, wall + EMERGENCY_CONFIRM_S
        ctx.setpoints.enabled = False
    seen = s.heartbeat_wall_s is not None and s.heartbeat_wall_s > d.since_wall_s
    acked = d.request is not None and d.request.ok
    if acked or (seen and (s.custom_mode in expected_modes(ctx.link.flavour, RTL if rtl else LAND) or not s.armed)):
        how = "acknowledged" if acked else ("its mode seen" if s.armed else "disarmed")
        log.info("vehicle %d: %s confirmed by the autopilot (%s)", ctx.cfg.sysid, name, how)
        ctx.finish(f"emergency {name} confirmed ({how})")
        return
    if wall >= d.deadline_wall_s:
        log.error("vehicle %d: %s not confirmed within %.0f s (%d sent); the autopilot's own failsafe "
                  "must take over", ctx.cfg.sysid, name, EMERGENCY_CONFIRM_S, ctx.stats["emergency_commands"])
        ctx.finish(f"emergency {name} not confirmed")
        return
    if d.request is not None and d.request.done:  # refused, or unanswered after its repeats: again
        log.warning("vehicle %d: %s: %s; asking again", ctx.cfg.sysid, name, d.request.error)
        d.sent_before += d.request.sends
        d.request = None
    if d.request is None:
        d.request = ctx.link.request_rtl() if rtl else ctx.link.request_land()
        ctx.modes.expect(ctx.link.flavour, RTL if rtl else LAND, wall)
    ctx.stats["emergency_commands"] = d.sent_before + d.request.sends
