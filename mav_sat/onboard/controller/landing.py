"""The end of a flight, the phases RETURNING and LANDING of the flight state machine: fly home
at the flight altitude, land, wait (bounded) for touchdown, one tick at a time.

Home is the area placement's ``home_area_m`` (area frame, m), flown to at this agent's altitude
layer even when it lies outside the area's fence (``SetpointStream.set_home``; the pre-flight
check bounds how far): each vehicle stays in its own layer until it is over its own home, and
only there descends. The flight home may take ``distance / return_speed_m_s + RETURN_MARGIN_S``
of wall time (arrived within 0.5 m); if it is not home by then the autopilot's own RTL takes
over (at the RTL altitude the pre-flight check found at the layer) instead of a landing where
it is, through the layers below. A new signal on the way home still lands where it is (the
operator's second stop). Then (LANDING) LAND is requested (acknowledged, or repeated with the
confirmation field, ``link.requests``) and the HEARTBEAT read: it is requested again only while
the mode is not LAND yet (every ``LAND_REPEAT_WALL_S``, once the last request is answered or
gave up), never blindly. The wait ends when the vehicle disarms (autopilots disarm a few seconds after
touchdown), 5 s after the touchdown if it does not, when the link is lost (the airborne
checks: ``controller.reactions``), when someone else changes the mode (then the controller
stops commanding), or after ``timeout_s``: the autopilot then finishes on its own.
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING

from mav_sat.onboard.controller.modewatch import LAND, RTL, expected_modes
from mav_sat.onboard.controller.phase import Phase

if TYPE_CHECKING:
    from mav_sat.onboard.controller.context import FlightContext

log = logging.getLogger(__name__)

__all__ = ["begin_return", "continue_return", "landing", "returning", "return_timeout_s"]

#: Wall time the flight home may take beyond distance / return_speed_m_s (s).
RETURN_MARGIN_S = 30.0
#: Home reached when within this horizontally (m).
HOME_TOL_M = 0.5
#: MAV_LANDED_STATE_ON_GROUND.
LANDED_STATE_ON_GROUND = 1
#: Wall time after touchdown to wait for the disarm (s).
DISARM_WAIT_S = 5.0
#: LAND is sent again when the mode is still not LAND this long after the last one (wall s).
LAND_REPEAT_WALL_S = 2.0
#: Wall time the landing may take, from LAND commanded to disarmed (s).
LAND_TIMEOUT_S = 60.0


def return_timeout_s(distance_m: float, return_speed_m_s: float) -> float:
    """Wall time the flight home may take: ``distance_m / return_speed_m_s + RETURN_MARGIN_S``."""
    return distance_m / return_speed_m_s + RETURN_MARGIN_S


def begin_return(ctx: FlightContext, go_home: bool = True, land_timeout_s: float = LAND_TIMEOUT_S) -> None:
    """Into RETURNING (home at the flight altitude), or straight into LANDING (home already, on the
    ground, not ours to fly, or ``go_home`` False: land where it is, e.g. during the take-off,
    whose climb a setpoint at the flight altitude would finish)."""
    reason = ctx.stop_requested or ("all episodes done" if ctx.all_done else "steps reached")
    log.info("vehicle %d: returning and landing (%s)", ctx.cfg.sysid, reason)
    ctx.land_timeout_s = land_timeout_s
    assert ctx.placement is not None
    hx, hy = ctx.placement.home_area_m
    here = ctx.own_area()
    dist = math.hypot(here[0] - hx, here[1] - hy) if here is not None else 0.0
    s = ctx.link.state
    if go_home and s.armed and s.in_air() and dist >= HOME_TOL_M and ctx.setpoints.enabled:
        stop = ctx.stop_requested
        ctx.transition(Phase.RETURNING, f"{reason}: home is {dist:.1f} m away")
        ctx.data.stop_at_entry = stop
        ctx.data.deadline_wall_s = time.monotonic() + return_timeout_s(dist, ctx.cfg.return_speed_m_s)
        ctx.data.bound_s = return_timeout_s(dist, ctx.cfg.return_speed_m_s)
        ctx.setpoints.set_home(hx, hy, ctx.cfg.flight_altitude_m)
        return
    _land(ctx, LAND, reason if go_home else f"{reason}: landing where it is", land_timeout_s)


def continue_return(ctx: FlightContext) -> None:
    """Back in RETURNING after a hold (the link came back): the way home goes on, bounded again."""
    assert ctx.placement is not None
    hx, hy = ctx.placement.home_area_m
    here = ctx.own_area()
    dist = math.hypot(here[0] - hx, here[1] - hy) if here is not None else 0.0
    ctx.data.stop_at_entry = ctx.stop_requested
    ctx.data.deadline_wall_s = time.monotonic() + return_timeout_s(dist, ctx.cfg.return_speed_m_s)
    ctx.data.bound_s = return_timeout_s(dist, ctx.cfg.return_speed_m_s)
    ctx.setpoints.enabled = True
    ctx.setpoints.set_home(hx, hy, ctx.cfg.flight_altitude_m)


def _land(ctx: FlightContext, what: str, reason: str, timeout_s: float) -> None:
    ctx.transition(Phase.LANDING, reason)
    ctx.data.land_what = what
    ctx.data.deadline_wall_s = time.monotonic() + timeout_s


def returning(ctx: FlightContext) -> None:
    """RETURNING, one tick: stream home at the layer; home, LANDING; a new signal, LANDING where it
    is; the bound over, LANDING by the autopilot's RTL (at its layer)."""
    assert ctx.placement is not None
    hx, hy = ctx.placement.home_area_m
    timeout = ctx.land_timeout_s
    if ctx.stop_requested != ctx.data.stop_at_entry:
        log.warning("vehicle %d: %s on the way home: landing here", ctx.cfg.sysid, ctx.stop_requested)
        _land(ctx, LAND, f"{ctx.stop_requested} on the way home: landing here", timeout)
        return
    ctx.setpoints.stream(ctx.io.ap_now())
    here = ctx.own_area()
    if here is not None and math.hypot(here[0] - hx, here[1] - hy) < HOME_TOL_M:
        _land(ctx, LAND, "home", timeout)
        return
    if time.monotonic() >= ctx.data.deadline_wall_s:
        log.warning("vehicle %d: not home after %.0f s; commanding the autopilot's RTL (at its layer)",
                    ctx.cfg.sysid, ctx.data.bound_s)
        _land(ctx, RTL, f"not home after {ctx.data.bound_s:.0f} s: the autopilot's RTL", timeout)


def landing(ctx: FlightContext) -> None:
    """LANDING, one tick: LAND (or RTL) sent again only while the HEARTBEAT does not show it
    (every ``LAND_REPEAT_WALL_S``), never blindly; done when disarmed, ``DISARM_WAIT_S`` after the
    touchdown, or when the bound runs out (the autopilot finishes on its own)."""
    d, s = ctx.data, ctx.link.state
    if not s.armed and not d.landing_sent:
        ctx.finish("on the ground already")
        return
    wall = time.monotonic()
    if wall >= d.deadline_wall_s:
        log.warning("vehicle %d: not landed after %.0f s; leaving it to the autopilot", ctx.cfg.sysid,
                    ctx.land_timeout_s)
        ctx.finish("not landed in time: left to the autopilot")
        return
    land_modes = expected_modes(ctx.link.flavour, d.land_what)
    if s.landed_state == LANDED_STATE_ON_GROUND and d.touchdown_wall_s is None and d.landing_sent:
        d.touchdown_wall_s = wall
    # done when disarmed (autopilots disarm a few seconds after touchdown), or a while
    # after the touchdown if this one does not
    if d.landing_sent and (not s.armed or (d.touchdown_wall_s is not None
                                           and wall - d.touchdown_wall_s > DISARM_WAIT_S)):
        log.info("vehicle %d: landed (armed %s, landed state %d)", ctx.cfg.sysid, s.armed, s.landed_state)
        ctx.finish("landed")
        return
    in_land = s.custom_mode in land_modes and s.heartbeat_wall_s is not None and s.heartbeat_wall_s > d.last_cmd_wall_s
    if d.request is not None:  # LAND / RTL under way: acknowledged, refused or unanswered after its repeats
        if not d.request.done:
            return
        if d.request.error is not None:
            log.warning("vehicle %d: %s; asking again while the mode is not %s", ctx.cfg.sysid, d.request.error,
                        d.land_what.upper())
        else:  # accepted: from now on only its modes
            ctx.modes.expect(ctx.link.flavour, d.land_what, wall)
        d.request = None
    if d.touchdown_wall_s is None and not in_land and wall - d.last_cmd_wall_s >= LAND_REPEAT_WALL_S:
        d.request = ctx.link.request_rtl() if d.land_what == RTL else ctx.link.request_land()
        ctx.stats["land_commands"] += 1
        ctx.modes.expect_also(ctx.link.flavour, d.land_what, wall)  # the mode flown until it is accepted
        ctx.setpoints.enabled = False  # the autopilot lands: no setpoint may pull it elsewhere
        d.last_cmd_wall_s, d.landing_sent = wall, True
