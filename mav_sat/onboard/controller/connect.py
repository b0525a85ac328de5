"""Connection and taking control: from a link that is not yet open to a vehicle in offboard
at the flight altitude, heading for the start cell -- when, and only when, the controller may.

The handlers of the phases CONNECTING, WAIT_GO, ARMING, TAKING_OFF and WAIT_HANDOVER of the
flight state machine (``controller.phase``), each one tick over the
:class:`~mav_sat.onboard.controller.context.FlightContext` (the I/O was pumped by the tick).

CONNECTING (:func:`connecting`): connect (the link's request, done at the first HEARTBEAT), ask
for the telemetry the controller needs, then tick by tick wait (bounded by ``healthy_timeout_s``)
for a healthy vehicle with a home, open the ranging link, place the area on Earth
(:func:`area_placement`), open the swarm link, then :func:`take_control` decides what the
controller may do (below). With the go, ARMING: arm (ArduCopter: GUIDED first, the link does
it), then TAKING_OFF: take off, wait (bounded by ``takeoff_timeout_s``) for this agent's altitude
layer, enter offboard (PX4 OFFBOARD / ArduPilot GUIDED) at the current position, send the start
cell (TO_START). A signal (SIGTERM) ends every wait: while connecting (the link raises
:class:`~mav_sat.onboard.link.base.LinkStopped` in its own wait) and while arming is retried
nothing is armed; a signal that comes while the autopilot arms is not followed by a take-off
(the vehicle is disarmed on the ground); during the take-off the controller lands where it is
(the climb is vertical above home; a flight "home" at the flight altitude would finish the
climb).

Authority (decided in :func:`take_control`, one place):

====================================  ===========================================================
the vehicle, as found                 what the controller does
====================================  ===========================================================
on the ground, no go                  the pre-flight checks (a refusal: exit 5), then phase WAIT_GO:
                                      logs "waiting for the go" once, keeps pumping I/O, never
                                      arms; a signal ends it (exit 0, nothing armed)
on the ground, with the go            arm, take off, offboard, start cell. The go is ``fly --arm``
                                      (``ControllerConfig.arm``) or the arm order of a START team
                                      command (``mav-sat start --arm``, :mod:`mav_sat.onboard.start`)
airborne in OFFBOARD / GUIDED         the operator's hand-over: continue to the start cell (no
                                      mode commanded)
airborne in any other mode            phase WAIT_HANDOVER: no mode is commanded (a pilot's mode,
                                      the autopilot's own failsafe, or what a restart finds); the
                                      controller waits for the operator to select OFFBOARD /
                                      GUIDED, then continues; landed or disarmed meanwhile: left
                                      on the ground (exit 3); a signal ends it (exit 0)
armed on the ground, not by us        phase WAIT_HANDOVER, go or not: nothing is sent (a setpoint
                                      could lift it); disarmed by the autopilot (PX4
                                      COM_DISARM_LAND / COM_DISARM_PRFLT, ArduCopter at touchdown
                                      in LAND / RTL or after DISARM_DELAY): left there (exit 3);
                                      taken off by the pilot: the airborne rule above
after a failsafe (``rearm`` False)    never armed: on the ground it is left there
====================================  ===========================================================

The go counts only for a vehicle found on the ground: a restarted ``fly --arm`` that finds its
vehicle airborne in a pilot's mode never arms or takes it, and once that vehicle has landed
under the pilot it stays there. While waiting for the operator the controller streams a hold
setpoint at the vehicle's current position
(:meth:`~mav_sat.onboard.controller.setpoints.SetpointStream.hold_here`): PX4 refuses a switch
to OFFBOARD without a setpoint stream, and outside OFFBOARD / GUIDED both firmwares ignore it.

Arming: an autopilot that refuses for a while (PX4 for a few seconds after boot and after a
landing, while its pre-flight checks run: MAV_RESULT TEMPORARILY_REJECTED; ArduPilot's pre-arm
checks: FAILED) is asked again every ``ARM_RETRY_PERIOD_S`` for up to ``arm_retry_s`` (wall
s), each time through the link's own arming rules (ArduCopter: GUIDED first); the vehicle is
never armed once a signal came, and the controller says why it gives up.

Placement: with ``area_origin`` the area's corner is that geodetic point; without it the area
is placed so that the vehicle's home (on the ground) is the scenario's agent start
(:func:`placement_for_home`, WGS-84 radii from :func:`mav_sat.onboard.frames.earth_radii_m`):
a lone vehicle only, since real homes are metres apart and each vehicle would search its own
area (the controller refuses a team without ``area_origin``).
"""

from __future__ import annotations

import logging
import math
import time
from typing import TYPE_CHECKING, Any

import mav_sat.onboard.controller.preflight as preflight
from mav_sat.onboard.controller.modewatch import OFFBOARD, TAKEOFF
from mav_sat.onboard.controller.phase import Phase
from mav_sat.onboard.frames import AreaPlacement, GeodeticOrigin, earth_radii_m
from mav_sat.onboard.link.base import CommandRefused, LinkError, VehicleState
from mav_sat.onboard.swarm import SwarmLink

if TYPE_CHECKING:
    from mav_sat.onboard.controller.context import FlightContext

log = logging.getLogger(__name__)

__all__ = ["area_placement", "arming", "connecting", "handed_over", "home_of", "parse_origin", "placement_for_home",
           "take_control", "taking_off", "wait_go", "wait_handover"]

#: Reached the flight altitude when within this (m).
TAKEOFF_ALT_TOL_M = 0.5
#: Ask again this often while the autopilot refuses to arm (wall s).
ARM_RETRY_PERIOD_S = 1.5
#: While connecting, ask for the telemetry again this often until it comes (wall s).
TELEMETRY_REQUEST_PERIOD_S = 2.0


def parse_origin(text: str) -> GeodeticOrigin:
    """``"LAT,LON,ALT"`` (deg, deg, m) -> :class:`GeodeticOrigin` (which checks the ranges)."""
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--area-origin must be LAT,LON,ALT (deg, deg, m), got {text!r}") from None
    return GeodeticOrigin(lat, lon, alt)


def placement_for_home(home_lat_deg: float, home_lon_deg: float, home_amsl_m: float,
                       home_area_m: tuple[float, float]) -> AreaPlacement:
    """The area placement whose point ``home_area_m`` (on the ground) is the given home."""
    hx, hy = home_area_m
    lat0 = home_lat_deg
    for _ in range(3):  # the radii depend (weakly) on the origin's latitude
        r_m, _ = earth_radii_m(lat0)
        lat0 = home_lat_deg - math.degrees(hy / r_m)
    _, r_n = earth_radii_m(lat0)
    lon0 = home_lon_deg - math.degrees(hx / (r_n * math.cos(math.radians(lat0))))
    return AreaPlacement(GeodeticOrigin(lat0, lon0, home_amsl_m), home_area_m=(hx, hy))


def home_of(state: VehicleState) -> tuple[float, float, float]:
    """The vehicle's home ``(lat_deg, lon_deg, amsl_m)``: HOME_POSITION, or without one the
    ground below the vehicle (its position minus its height above home)."""
    home = state.home
    if home is None and state.geodetic is not None:  # no HOME_POSITION: the ground below us
        home = (state.geodetic[0], state.geodetic[1], state.geodetic[2] - state.geodetic[3])
    if home is None:
        raise LinkError("no home position from the autopilot")
    return home


def area_placement(area_origin: str, home: tuple[float, float, float],
                   start_m: tuple[float, float]) -> AreaPlacement:
    """The area on Earth: its corner at ``area_origin`` (``"LAT,LON,ALT"``) with home where it
    falls, or (``area_origin`` empty) home at the agents' start ``start_m`` (area frame, m)."""
    if area_origin:
        origin = parse_origin(area_origin)
        hx, hy, _ = AreaPlacement(origin).geodetic_to_area(home[0], home[1], home[2])
        return AreaPlacement(origin, home_area_m=(float(hx), float(hy)))
    return placement_for_home(home[0], home[1], home[2], start_m)


def connecting(ctx: FlightContext) -> None:
    """CONNECTING, one tick: first the link's connect request (done at the first HEARTBEAT,
    bounded by ``connect_timeout_s``; the pump advances it from the next tick on); then, each
    tick, the telemetry the controller needs (asked again every ``TELEMETRY_REQUEST_PERIOD_S``,
    bounded by ``healthy_timeout_s``); once it is in, the ranging link, the area placement, the
    swarm, and :func:`take_control`.

    Raises:
        LinkError: no HEARTBEAT or no healthy vehicle within the bounds (names what never came).
    """
    cfg, d = ctx.cfg, ctx.data
    if ctx.stop_requested:
        log.warning("vehicle %d: %s while connecting", cfg.sysid, ctx.stop_requested)
        ctx.finish(f"{ctx.stop_requested} while connecting: nothing armed")
        return
    wall = time.monotonic()
    if not d.healthy:
        log.info("vehicle %d: connecting to the autopilot on %s", cfg.sysid, cfg.autopilot_url)
        d.request = ctx.link.request_connect(cfg.connect_timeout_s)
        d.healthy = True  # open: the pump reads the link from the next tick on
        return
    if not d.connected:
        if not d.request.done:
            return
        req, d.request = d.request, None
        req.result()  # NoHeartbeat / LinkError: what never came
        log.info("vehicle %d: autopilot system %d (%s) on %s", cfg.sysid, ctx.link.state.sysid,
                 ctx.link.state.flavour, cfg.autopilot_url)
        d.connected = True
        d.deadline_wall_s = wall + cfg.healthy_timeout_s
        return
    missing = ctx.link.missing_telemetry()
    if missing:
        if wall >= d.deadline_wall_s:
            raise LinkError(f"vehicle {ctx.link.state.sysid} on {cfg.autopilot_url} not healthy within "
                            f"{cfg.healthy_timeout_s} s: no {', '.join(missing)}; does the autopilot stream "
                            "telemetry (ArduPilot: stream rates / SET_MESSAGE_INTERVAL)?")
        if wall >= d.next_request_wall_s:
            ctx.link.request_telemetry()
            d.next_request_wall_s = wall + TELEMETRY_REQUEST_PERIOD_S
        return
    if ctx.ranging_link is not None:
        ctx.ranging_link.open()  # type: ignore[attr-defined]
        ctx.io.ranging_open = True
    ctx.placement = area_placement(cfg.area_origin, home_of(ctx.link.state), ctx.start)
    s = ctx.link.state
    if s.ekf_origin is not None or s.home_local_ned is not None:
        log.info("vehicle %d: EKF origin %s, home at %s from it (local NED, m): setpoints are geodetic",
                 cfg.sysid, s.ekf_origin, s.home_local_ned)
    log.info("area placement: origin %s, home at %s (area frame)", ctx.placement.origin,
             ctx.placement.home_area_m)
    if cfg.swarm_url is not None:
        ctx.swarm = SwarmLink(cfg.swarm_url, cfg.sysid, ctx.peers, ctx.placement, ctx.signing_key)
    take_control(ctx)


def take_control(ctx: FlightContext, rearm: bool = True) -> None:
    """Decide what the controller may do with the vehicle as it finds it (see "Authority" in the
    module docstring): continue an airborne vehicle in OFFBOARD / GUIDED (TO_START); wait for the
    operator (WAIT_HANDOVER) with one armed in any other mode, airborne or on the ground (armed
    by someone else, or left armed by a controller before a restart: never armed, taken off or
    commanded by this one); wait for the go (WAIT_GO) with a disarmed one on the ground and no
    go yet; with the go, ARMING. Returns at once (one transition).

    ``rearm`` False (after a failsafe) never arms: a vehicle on the ground raises LinkError.
    """
    cfg, s = ctx.cfg, ctx.link.state
    if s.armed and s.in_air():
        if s.offboard_active():
            handed_over(ctx)
        else:
            wait_for_operator(ctx)
        return
    if not rearm:
        raise LinkError(f"vehicle {cfg.sysid} is not armed and airborne (armed {s.armed}, mode {s.mode}): "
                        "it is not taken off again after a failsafe")
    if s.armed:  # armed on the ground, not by this controller: not ours (whatever the go)
        wait_for_operator(ctx)
        return
    if not ctx.go_by:
        wait_for_go(ctx)
        return
    ctx.transition(Phase.ARMING, f"the go ({ctx.go_by})")
    ctx.data.stage = "checks"
    ctx.data.checks = preflight.start_checks(ctx)


def _finish_arming_stage(ctx: FlightContext) -> Any:
    """The ARMING request of this stage, once done (None while under way)."""
    d = ctx.data
    if d.request is None or not d.request.done:
        return None
    req, d.request = d.request, None
    return req


def arming(ctx: FlightContext) -> None:
    """ARMING, one tick, by stages: the pre-flight checks (their parameters asked for), then the
    arm request when the next attempt is due (see "Arming" in the module docstring), then the
    take-off request, then TAKING_OFF. A signal before the vehicle armed ends the flight with
    nothing armed; one while the arm request was under way disarms it on the ground.

    Raises:
        PreflightRefused: a check refused (exit 5).
        CommandRefused: an arming refusal that will not pass, or ``arm_retry_s`` ran out.
        LinkError: a request unanswered after its repeats, or the take-off refused.
    """
    cfg, d = ctx.cfg, ctx.data
    if d.stage == "checks":
        if ctx.stop_requested:
            log.warning("vehicle %d: %s before arming", cfg.sysid, ctx.stop_requested)
            ctx.finish(f"{ctx.stop_requested} before arming: nothing armed")
            return
        if not preflight.checks_passed(ctx, d.checks):
            return
        d.checks = None
        d.stage = "arm"
        d.deadline_wall_s = time.monotonic() + cfg.arm_retry_s
    if d.stage == "arm":
        if d.request is None:
            if ctx.stop_requested:
                log.warning("vehicle %d: %s before arming", cfg.sysid, ctx.stop_requested)
                ctx.finish(f"{ctx.stop_requested} before arming: nothing armed")
                return
            if time.monotonic() < d.next_wall_s:
                return
            d.tries += 1
            d.request = ctx.link.request_arm()
        req = _finish_arming_stage(ctx)
        if req is None:
            return
        if isinstance(req.error, CommandRefused):
            exc = req.error
            left = d.deadline_wall_s - time.monotonic()
            if not exc.retriable or left < ARM_RETRY_PERIOD_S:
                if exc.retriable:
                    raise CommandRefused(
                        f"vehicle {cfg.sysid}: arming still refused after {cfg.arm_retry_s:.0f} s ({d.tries} attempts, "
                        f"last: {exc}); check the autopilot's pre-flight / pre-arm messages (STATUSTEXT, e.g. "
                        "in a ground station)", exc.what, exc.result, False) from exc
                raise exc
            if d.tries == 1:
                log.warning("vehicle %d: %s; asking again every %.1f s for up to %.0f s (autopilots refuse "
                            "for a while after boot or a landing)", cfg.sysid, exc, ARM_RETRY_PERIOD_S, cfg.arm_retry_s)
            ctx.stats["arm_refusals"] += 1
            d.next_wall_s = time.monotonic() + ARM_RETRY_PERIOD_S
            return
        req.result()  # unanswered: LinkError
        if d.tries > 1:
            log.info("vehicle %d: armed at attempt %d", cfg.sysid, d.tries)
        ctx.armed_by = ctx.go_by
        if ctx.stop_requested:  # a signal while the autopilot was arming: no take-off
            log.warning("vehicle %d: %s while arming: disarming on the ground, no take-off", cfg.sysid,
                        ctx.stop_requested)
            d.stage = "disarm"
            d.request = ctx.link.request_disarm()
        else:
            d.stage = "takeoff"
            d.request = ctx.link.request_takeoff(cfg.flight_altitude_m)
    if d.stage == "disarm":
        req = _finish_arming_stage(ctx)
        if req is None:
            return
        if req.error is not None:
            log.warning("vehicle %d: disarming: %s (the autopilot disarms a vehicle left on the ground itself)",
                        cfg.sysid, req.error)
        ctx.finish(f"{ctx.stop_requested} while arming: disarmed on the ground")
        return
    if d.stage == "takeoff":
        req = _finish_arming_stage(ctx)
        if req is None:
            return
        req.result()  # refused or unanswered: LinkError (the emergency lands an armed vehicle)
        ctx.modes.expect(ctx.link.flavour, TAKEOFF, time.monotonic())
        ctx.transition(Phase.TAKING_OFF, f"armed ({ctx.armed_by}), take-off accepted")
        ctx.data.deadline_wall_s = time.monotonic() + cfg.takeoff_timeout_s


def taking_off(ctx: FlightContext) -> None:
    """TAKING_OFF, one tick (a signal is the airborne checks': land where it is): at the layer,
    request offboard (PX4 OFFBOARD / ArduPilot GUIDED) at the current position; once accepted,
    head for the start cell (TO_START).

    Raises:
        LinkError: the layer not reached within ``takeoff_timeout_s``, or offboard refused.
    """
    cfg, d = ctx.cfg, ctx.data
    alt = cfg.flight_altitude_m
    if d.request is not None:
        if not d.request.done:
            return
        req, d.request = d.request, None
        req.result()  # refused or unanswered: LinkError (the emergency lands the vehicle)
        ctx.setpoints.enabled = True
        ctx.modes.expect(ctx.link.flavour, OFFBOARD, time.monotonic())
        ctx.setpoints.set(*ctx.slot)
        ctx.transition(Phase.TO_START, f"at {alt:g} m, in offboard")
        log.info("vehicle %d in offboard at %.1f m, flying to the start cell", cfg.sysid, alt)
        replay_pending_start(ctx)
        return
    here = ctx.own_area()
    if here is None or abs(here[2] - alt) >= TAKEOFF_ALT_TOL_M:
        if time.monotonic() >= d.deadline_wall_s:
            raise LinkError(f"vehicle {cfg.sysid} did not reach {alt} m within {cfg.takeoff_timeout_s:.0f} s")
        return
    c = ctx.decider.fence_point(here[0], here[1])
    # while the switch is under way the take-off's modes still hold (PX4 TAKEOFF / HOLD), and OFFBOARD
    ctx.modes.expect(ctx.link.flavour, TAKEOFF, time.monotonic(), also=OFFBOARD)
    d.request = ctx.link.request_offboard_global(*ctx.setpoints.to_global(c.x_m, c.y_m), c.altitude_m)
    taking_off(ctx)  # answered at once by some links


def wait_for_go(ctx: FlightContext) -> None:
    """Into WAIT_GO: on the ground, connected, nothing armed. The pre-flight checks run first
    (their parameters asked for), so that the operator learns of a refusal before giving the go
    (they run again at the go); then "waiting for the go" is said once (:func:`wait_go`)."""
    ctx.transition(Phase.WAIT_GO, "on the ground, no go")
    ctx.start_waiting()
    ctx.data.stage = "checks"
    ctx.data.checks = preflight.start_checks(ctx)
    _wait_go_checks(ctx)


def _wait_go_checks(ctx: FlightContext) -> bool:
    """WAIT_GO's checks: True once they passed (then "waiting for the go" is said, once)."""
    d = ctx.data
    if d.stage != "checks":
        return True
    if not preflight.checks_passed(ctx, d.checks):
        return False
    d.checks, d.stage = None, "waiting"
    how = "mav-sat start --arm, or fly --arm" if ctx.swarm is not None else \
        "fly --arm: there is no swarm link for a team command"
    log.info("vehicle %d: waiting for the go (%s)", ctx.cfg.sysid, how)
    return True


def wait_for_operator(ctx: FlightContext) -> None:
    """Into WAIT_HANDOVER: armed in a mode the controller did not command (a pilot's, the
    autopilot's failsafe, or left from before a restart), airborne or on the ground; no mode is
    commanded, said once."""
    s = ctx.link.state
    want = "GUIDED" if ctx.link.flavour == "ardupilot" else "OFFBOARD"
    if s.in_air():
        log.warning("vehicle %d is airborne in %s: waiting for the operator to switch it to %s", ctx.cfg.sysid,
                    s.mode, want)
        why = f"airborne in {s.mode}: waiting for {want}"
    else:
        log.warning("vehicle %d is armed on the ground in %s, not by this controller: it is not armed, taken off "
                    "or commanded; waiting for the operator to switch it to %s once airborne, or for it to "
                    "disarm (autopilots disarm a landed vehicle by themselves)", ctx.cfg.sysid, s.mode, want)
        why = f"armed on the ground in {s.mode}, not ours"
    if ctx.recorder is not None:
        ctx.recorder.log_event("failsafe", why, t_s=None, agent_id=ctx.cfg.agent)
    ctx.modes.stop()
    ctx.setpoints.enabled = s.in_air()  # airborne: only the hold at the current position (ignored outside OFFBOARD)
    ctx.transition(Phase.WAIT_HANDOVER, why if not s.in_air() else f"airborne in {s.mode}, not ours")
    ctx.start_waiting()


def handed_over(ctx: FlightContext) -> None:
    """An airborne vehicle in OFFBOARD / GUIDED: the operator's hand-over. Continue from where it
    is to the start cell; no mode is commanded (it is in the one we fly in)."""
    s = ctx.link.state
    log.info("vehicle %d: airborne in %s: handed over by the operator, flying to the start cell", ctx.cfg.sysid,
             s.mode)
    ctx.stats["handovers"] += 1
    ctx.setpoints.enabled = True
    ctx.modes.expect(ctx.link.flavour, OFFBOARD, time.monotonic())
    ctx.setpoints.set(*ctx.slot)
    ctx.transition(Phase.TO_START, f"handed over in {s.mode}")
    replay_pending_start(ctx)


def replay_pending_start(ctx: FlightContext) -> None:
    """The last START team command heard while waiting (its copies may stop before the vehicle is
    up), acted on now: a running episode is rejoined, a coming one started from the start cell."""
    cmd, ctx.pending_start = ctx.pending_start, None
    if cmd is not None:
        from mav_sat.onboard.controller.protocol import on_team_command

        on_team_command(ctx, cmd)


def _signal_while_waiting(ctx: FlightContext) -> bool:
    if not ctx.stop_requested:
        return False
    waited = ctx.stop_waiting()
    log.info("vehicle %d: %s while waiting (%.0f s): nothing armed or commanded", ctx.cfg.sysid,
             ctx.stop_requested, waited)
    ctx.finish(f"{ctx.stop_requested} while waiting")
    return True


def wait_go(ctx: FlightContext) -> None:
    """WAIT_GO, one tick: a signal ends it (nothing armed, nothing commanded); the checks first;
    the go leads to the arming; a vehicle someone else armed (or took off) meanwhile is judged
    as at the start (never ours)."""
    s = ctx.link.state
    if _signal_while_waiting(ctx):
        return
    if not _wait_go_checks(ctx):
        return
    if ctx.go_by or s.armed:  # the go, or someone else armed it meanwhile
        waited = ctx.stop_waiting()
        if ctx.go_by and not s.armed:
            log.info("vehicle %d: the go (%s) after %.1f s", ctx.cfg.sysid, ctx.go_by, waited)
        take_control(ctx)


def wait_handover(ctx: FlightContext) -> None:
    """WAIT_HANDOVER, one tick: a signal ends it; disarmed under someone else, DONE (exit 3: left
    on the ground, never re-armed); armed on the ground, nothing is sent (it may take off under
    the pilot, or disarm); airborne, the operator's OFFBOARD / GUIDED continues to the start cell,
    and meanwhile the hold at the current position streams (PX4 refuses a switch to OFFBOARD
    without a setpoint stream above 2 Hz; outside OFFBOARD / GUIDED both ignore it, see
    :meth:`~mav_sat.onboard.controller.setpoints.SetpointStream.hold_here`)."""
    s = ctx.link.state
    if _signal_while_waiting(ctx):
        return
    if not s.armed or (ctx.data.stage == "airborne" and not s.in_air()):
        ctx.stop_waiting()
        ctx.setpoints.enabled = False
        log.warning("vehicle %d: landed or disarmed (mode %s) while it belonged to someone else: left on the "
                    "ground, never re-armed", ctx.cfg.sysid, s.mode)
        ctx.end_with(f"landed in {s.mode} under someone else")
        return
    if not s.in_air():  # armed on the ground, not ours: nothing goes out (a setpoint could lift it)
        ctx.setpoints.enabled = False
        return
    ctx.data.stage = "airborne"
    if s.offboard_active():
        ctx.stop_waiting()
        handed_over(ctx)
        return
    ctx.setpoints.enabled = True
    ctx.setpoints.hold_here(ctx.io.ap_now())
