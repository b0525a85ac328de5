"""Connection and taking control: from a link that is not yet open to a vehicle in offboard
at the flight altitude, heading for the start cell -- when, and only when, the controller may.

Sequence (:func:`connect_and_take_control`): connect (first HEARTBEAT), ask for the telemetry
the controller needs, wait for a healthy vehicle with a home, open the ranging link, place the
area on Earth (:func:`area_placement`), open the swarm link, then :func:`take_control` decides
what the controller may do (below). With the go: arm (ArduCopter: GUIDED first, the link does
it), take off, wait (bounded by ``takeoff_timeout_s``) for this agent's altitude layer, enter
offboard (PX4 OFFBOARD / ArduPilot GUIDED) at the current position, send the start cell. A
signal (SIGTERM) ends every wait: while connecting (and while arming is retried) the link
raises :class:`~mav_sat.onboard.link.base.LinkStopped`; a signal that comes while the
autopilot arms is not followed by a take-off (the vehicle is disarmed on the ground); during
the take-off the controller lands where it is (the climb is vertical above home; a flight
"home" at the flight altitude would finish the climb).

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
from typing import TYPE_CHECKING

import mav_sat.onboard.controller.preflight as preflight
from mav_sat.onboard.controller.modewatch import OFFBOARD, TAKEOFF
from mav_sat.onboard.controller.phase import Phase
from mav_sat.onboard.frames import AreaPlacement, GeodeticOrigin, earth_radii_m
from mav_sat.onboard.link.base import CommandRefused, LinkError, LinkStopped, VehicleState
from mav_sat.onboard.swarm import SwarmLink

if TYPE_CHECKING:
    from mav_sat.onboard.controller.loop import FlightController

log = logging.getLogger(__name__)

__all__ = ["arm", "area_placement", "connect_and_take_control", "handed_over", "home_of", "parse_origin",
           "placement_for_home", "take_control", "wait_for_go", "wait_for_operator", "wait_tick"]

#: Reached the flight altitude when within this (m).
TAKEOFF_ALT_TOL_M = 0.5
#: Ask again this often while the autopilot refuses to arm (wall s).
ARM_RETRY_PERIOD_S = 1.5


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


def connect_and_take_control(ctl: FlightController) -> None:
    """Connect, wait for a healthy vehicle, place the area, open the swarm, take control."""
    cfg = ctl.cfg
    log.info("vehicle %d: connecting to the autopilot on %s", cfg.sysid, cfg.autopilot_url)
    ctl.link.connect(cfg.connect_timeout_s)
    log.info("vehicle %d: autopilot system %d (%s) on %s", cfg.sysid, ctl.link.state.sysid,
             ctl.link.state.flavour, cfg.autopilot_url)
    ctl.link.request_telemetry()
    ctl.link.wait_healthy(cfg.healthy_timeout_s)
    if ctl.ranging_link is not None:
        ctl.ranging_link.open()  # type: ignore[attr-defined]
    ctl.placement = area_placement(cfg.area_origin, home_of(ctl.link.state), ctl.start)
    s = ctl.link.state
    if s.ekf_origin is not None or s.home_local_ned is not None:
        log.info("vehicle %d: EKF origin %s, home at %s from it (local NED, m): setpoints are geodetic",
                 cfg.sysid, s.ekf_origin, s.home_local_ned)
    log.info("area placement: origin %s, home at %s (area frame)", ctl.placement.origin,
             ctl.placement.home_area_m)
    if cfg.swarm_url is not None:
        ctl.swarm = SwarmLink(cfg.swarm_url, cfg.sysid, ctl.peers, ctl.placement, ctl.signing_key)
    take_control(ctl)


def arm(ctl: FlightController) -> None:
    """Arm, asking again while the autopilot refuses for a while (see the module docstring).

    The pre-flight checks (``controller.preflight``) run first: a refusal never arms.

    Raises:
        PreflightRefused: a pre-flight check refused (exit 5).
        LinkStopped: a signal came before the vehicle was armed.
        CommandRefused: a refusal that will not pass, or ``arm_retry_s`` ran out.
    """
    preflight.run_checks(ctl)
    cfg = ctl.cfg
    deadline = time.monotonic() + cfg.arm_retry_s
    tries = 0
    while True:
        if ctl.stop_requested:
            raise LinkStopped(f"{ctl.stop_requested} before arming")
        tries += 1
        try:
            ctl.link.arm()
            if tries > 1:
                log.info("vehicle %d: armed at attempt %d", cfg.sysid, tries)
            return
        except CommandRefused as exc:
            left = deadline - time.monotonic()
            if not exc.retriable or left < ARM_RETRY_PERIOD_S:
                if exc.retriable:
                    raise CommandRefused(
                        f"vehicle {cfg.sysid}: arming still refused after {cfg.arm_retry_s:.0f} s ({tries} attempts, "
                        f"last: {exc}); check the autopilot's pre-flight / pre-arm messages (STATUSTEXT, e.g. "
                        "in a ground station)", exc.what, exc.result, False) from exc
                raise
            if tries == 1:
                log.warning("vehicle %d: %s; asking again every %.1f s for up to %.0f s (autopilots refuse "
                            "for a while after boot or a landing)", cfg.sysid, exc, ARM_RETRY_PERIOD_S,
                            cfg.arm_retry_s)
            ctl.stats["arm_refusals"] += 1
        wait_until = time.monotonic() + ARM_RETRY_PERIOD_S
        while time.monotonic() < wait_until and not ctl.stop_requested:
            ctl.pump(0.05)


def take_control(ctl: FlightController, rearm: bool = True) -> None:
    """Decide what the controller may do with the vehicle as it finds it (see "Authority" in the
    module docstring), then do it: continue an airborne vehicle in OFFBOARD / GUIDED; wait for the
    operator (phase WAIT_HANDOVER) with one airborne in any other mode; wait for the go (phase
    WAIT_GO) with one on the ground and no go yet; with the go, arm, take off, enter offboard at
    the current position and head for the start cell.

    ``rearm`` False (after a failsafe) never arms: a vehicle on the ground raises LinkError.
    Raises LinkError when an autopilot refuses; returns early (phase RETURNING, then DONE) on a
    signal during take-off, and as soon as someone else changes the mode.
    """
    cfg, s = ctl.cfg, ctl.link.state
    alt = cfg.flight_altitude_m
    if s.armed and s.in_air():
        if s.offboard_active():
            handed_over(ctl)
        else:
            wait_for_operator(ctl)
        return
    if not rearm:
        raise LinkError(f"vehicle {cfg.sysid} is not armed and airborne (armed {s.armed}, mode {s.mode}): "
                        "it is not taken off again after a failsafe")
    if not ctl.go_by:
        wait_for_go(ctl)
        return
    arm(ctl)
    ctl.armed_by = ctl.go_by
    if ctl.stop_requested:  # a signal while the autopilot was arming: no take-off
        log.warning("vehicle %d: %s while arming: disarming on the ground, no take-off", cfg.sysid,
                    ctl.stop_requested)
        ctl.link.disarm()
        ctl.phase = Phase.DONE
        return
    ctl.link.takeoff(alt)
    ctl.modes.expect(ctl.link.flavour, TAKEOFF, time.monotonic())
    deadline = time.monotonic() + cfg.takeoff_timeout_s
    while True:
        ctl.pump(0.02)
        if ctl.stop_requested:
            log.warning("vehicle %d: %s during take-off: landing where it is", cfg.sysid, ctl.stop_requested)
            ctl.return_and_land(go_home=False)
            return
        if ctl.check_mode():
            return
        here = ctl.own_area()
        if here is not None and abs(here[2] - alt) < TAKEOFF_ALT_TOL_M:
            break
        if time.monotonic() >= deadline:
            raise LinkError(f"vehicle {cfg.sysid} did not reach {alt} m within {cfg.takeoff_timeout_s:.0f} s")
    here = ctl.own_area()
    x, y = (here[0], here[1]) if here is not None else ctl.start
    c = ctl.decider.fence_point(x, y)
    ctl.setpoints.enabled = True
    ctl.link.start_offboard_global(*ctl.setpoints.to_global(c.x_m, c.y_m), c.altitude_m)
    ctl.modes.expect(ctl.link.flavour, OFFBOARD, time.monotonic())
    ctl.setpoints.set(ctl.start[0], ctl.start[1])
    ctl.phase = Phase.TO_START
    log.info("vehicle %d in offboard at %.1f m, flying to the start cell", cfg.sysid, alt)
    replay_pending_start(ctl)


def wait_for_go(ctl: FlightController) -> None:
    """Phase WAIT_GO: on the ground, connected, nothing armed; said once. The pre-flight checks run
    first, so that the operator learns of a refusal before giving the go (they run again at the go)."""
    preflight.run_checks(ctl)
    how = "mav-sat start --arm, or fly --arm" if ctl.swarm is not None else \
        "fly --arm: there is no swarm link for a team command"
    log.info("vehicle %d: waiting for the go (%s)", ctl.cfg.sysid, how)
    ctl.phase = Phase.WAIT_GO
    ctl.wait_since_wall_s = time.monotonic()


def wait_for_operator(ctl: FlightController) -> None:
    """Phase WAIT_HANDOVER: airborne in a mode the controller did not command (a pilot's, the
    autopilot's failsafe, or left from before a restart); no mode is commanded, said once."""
    s = ctl.link.state
    want = "GUIDED" if ctl.link.flavour == "ardupilot" else "OFFBOARD"
    log.warning("vehicle %d is airborne in %s: waiting for the operator to switch it to %s", ctl.cfg.sysid,
                s.mode, want)
    if ctl.recorder is not None:
        ctl.recorder.log_event("failsafe", f"airborne in {s.mode}: waiting for {want}", t_s=None,
                               agent_id=ctl.cfg.agent)
    ctl.modes.stop()
    ctl.setpoints.enabled = True  # only the hold at the current position goes out (ignored outside OFFBOARD)
    ctl.phase = Phase.WAIT_HANDOVER
    ctl.wait_since_wall_s = time.monotonic()


def handed_over(ctl: FlightController) -> None:
    """An airborne vehicle in OFFBOARD / GUIDED: the operator's hand-over. Continue from where it
    is to the start cell; no mode is commanded (it is in the one we fly in)."""
    s = ctl.link.state
    log.info("vehicle %d: airborne in %s: handed over by the operator, flying to the start cell", ctl.cfg.sysid,
             s.mode)
    ctl.stats["handovers"] += 1
    ctl.setpoints.enabled = True
    ctl.modes.expect(ctl.link.flavour, OFFBOARD, time.monotonic())
    ctl.setpoints.set(ctl.start[0], ctl.start[1])
    ctl.phase = Phase.TO_START
    replay_pending_start(ctl)


def replay_pending_start(ctl: FlightController) -> None:
    """The last START team command heard while waiting (its copies may stop before the vehicle is
    up), acted on now: a running episode is rejoined, a coming one started from the start cell."""
    cmd, ctl.pending_start = ctl.pending_start, None
    if cmd is not None:
        from mav_sat.onboard.controller.protocol import on_team_command

        on_team_command(ctl, cmd)


def wait_tick(ctl: FlightController) -> None:
    """One tick of WAIT_GO or WAIT_HANDOVER (the I/O was pumped by the caller): a signal ends it
    (nothing armed, nothing commanded); a go leads to the arming; a hand-over to the start cell;
    while waiting for the operator the hold at the current position streams (PX4 refuses a switch
    to OFFBOARD without a setpoint stream above 2 Hz; outside OFFBOARD / GUIDED both ignore it, see
    :meth:`~mav_sat.onboard.controller.setpoints.SetpointStream.hold_here`)."""
    s = ctl.link.state
    waited = time.monotonic() - ctl.wait_since_wall_s
    key = "waited_for_go_s" if ctl.phase == Phase.WAIT_GO else "waited_for_operator_s"
    if ctl.stop_requested:
        log.info("vehicle %d: %s while waiting (%.0f s): nothing armed or commanded", ctl.cfg.sysid,
                 ctl.stop_requested, waited)
        ctl.waited_s[key] += waited
        ctl.phase = Phase.DONE
        return
    if ctl.phase == Phase.WAIT_GO:
        if ctl.go_by or (s.armed and s.in_air()):  # the go, or someone else took off meanwhile
            ctl.waited_s[key] += waited
            if ctl.go_by:
                log.info("vehicle %d: the go (%s) after %.1f s", ctl.cfg.sysid, ctl.go_by, waited)
            take_control(ctl)
        return
    if not (s.armed and s.in_air()):
        ctl.waited_s[key] += waited
        ctl.setpoints.enabled = False
        log.warning("vehicle %d: landed or disarmed (mode %s) while it belonged to someone else: left on the "
                    "ground, never re-armed", ctl.cfg.sysid, s.mode)
        ctl.end_with(f"landed in {s.mode} under someone else")
        return
    if s.offboard_active():
        ctl.waited_s[key] += waited
        handed_over(ctl)
        return
    ctl.setpoints.hold_here(ctl.io.ap_now())
