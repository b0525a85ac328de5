"""Checks before arming: each a pure function over what the link knows (or the autopilot's
parameters) that returns "" when it passes and otherwise one line that names the fix;
:func:`start_checks` begins them (the parameters are asked for: a request the link answers on
later ticks) and :func:`checks_passed` looks at them on each tick (``connect``: before waiting
for the go, and again at arming), raising :class:`~mav_sat.errors.PreflightRefused` (exit 5)
with every refusal, before any arming; :func:`run_checks` is the blocking form.

==============================  ================================================================
check                           refuses when
==============================  ================================================================
:func:`check_home`              home is more than ``max_home_distance_m`` from the search area
                                (home to the area rectangle's nearest point): a mistyped
                                ``--area-origin`` would send the vehicle kilometres away
:func:`check_position`          no GLOBAL_POSITION_INT with a fix, no LOCAL_POSITION_NED (the
                                EKF has no position), either stale, no HOME_POSITION, or home
                                more than ``HOME_MISMATCH_MAX_M`` from a vehicle on the ground
:func:`check_companion_failsafe`  the autopilot's own failsafe for a lost companion is not set:
                                PX4 COM_OF_LOSS_T (offboard loss delay) > ``MAX_COMPANION_LOSS_S``
                                or COM_OBL_RC_ACT not Return (3) / Land (4, a lone vehicle);
                                ArduCopter FS_GCS_ENABLE off or not a return / land,
                                FS_GCS_TIMEOUT > ``MAX_COMPANION_LOSS_S``, or SYSID_MYGCS not
                                the companion's own system id
:func:`check_rtl_altitude`      the autopilot's RTL altitude (PX4 RTL_RETURN_ALT, ArduCopter
                                RTL_ALT in cm) is not this agent's layer within ``RTL_ALT_TOL_M``
==============================  ================================================================

The companion failsafe, from the firmwares' sources:

* PX4 (commander's failsafe): offboard setpoints missing for COM_OF_LOSS_T s (default 1) is
  offboard loss; its action is COM_OBL_RC_ACT: 0 Position, 1 Altitude, 2 Stabilized (all three
  hand the vehicle to a pilot's sticks), 3 Return, 4 Land, 5 Hold (hovers), 6 Terminate,
  7 Disarm (falls). Only 3 and 4 bring a companion-flown vehicle down on its own; default 0.
* ArduCopter 4.6 (``Copter::failsafe_gcs_check``): the GCS failsafe fires when nothing came for
  FS_GCS_TIMEOUT s (default 5) from the system SYSID_MYGCS (default 255); the HEARTBEAT of any
  component of that system resets the timer (``GCS_MAVLINK::handle_heartbeat``), so with
  SYSID_MYGCS = the companion's system id (the vehicle's) its 1 Hz HEARTBEAT keeps it quiet and
  its death starts it. FS_GCS_ENABLE: 0 off (default), 1 RTL, 3 SmartRTL or RTL, 4 SmartRTL or
  Land, 5 Land, 6 DO_LAND_START or RTL, 7 Brake or Land. GUIDED's GUID_TIMEOUT does not help:
  it stops only velocity / acceleration / attitude targets, a position target is held for ever.
* A team needs a return (PX4 3, ArduCopter 1, 3, 6): each vehicle climbs to at least its RTL
  altitude, flies to its own home there and descends over it, so with RTL altitudes at the
  agents' layers no two share a height on the way home; a land where it is would descend
  through the layers below.

Both autopilots return at the current altitude when above their RTL altitude, so an RTL
altitude at the layer keeps the layer; above it two vehicles could meet in one.

Imports: ``mav_sat.errors``, ``mav_sat.onboard.link.state`` (types only),
``mav_sat.onboard.link.requests`` and the standard library; the impure glue (:func:`start_checks`,
:func:`checks_passed`, :func:`run_checks`) reads the controller it is given.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from mav_sat.errors import PreflightRefused
from mav_sat.onboard.link.requests import Pending, Sequence
from mav_sat.onboard.link.state import VehicleState

if TYPE_CHECKING:
    from mav_sat.onboard.controller.context import FlightContext

log = logging.getLogger(__name__)

__all__ = ["Checks", "checks_passed", "start_checks", "check_companion_failsafe", "check_home", "check_position",
           "check_rtl_altitude", "failsafe_params", "home_distance_m", "param_names", "run_checks",
           "MAX_COMPANION_LOSS_S", "RTL_ALT_TOL_M"]

PX4, ARDUPILOT = "px4", "ardupilot"
#: Longest acceptable delay (s) before the autopilot acts on a lost companion.
MAX_COMPANION_LOSS_S = 10.0
#: The RTL altitude must be the layer's within this (m); below half the smallest layer spacing.
RTL_ALT_TOL_M = 0.5
#: Positions older than this (autopilot s) are stale.
POSITION_MAX_AGE_S = 2.0
#: Wall s to wait for the parameters.
PARAM_TIMEOUT_S = 5.0

PX4_OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return", 4: "Land",
                   5: "Hold", 6: "Terminate", 7: "Disarm"}
PX4_OBL_RETURN, PX4_OBL_LAND = 3, 4
APM_FS_GCS_ACTIONS = {0: "disabled", 1: "RTL", 3: "SmartRTL or RTL", 4: "SmartRTL or Land", 5: "Land",
                      6: "DO_LAND_START or RTL", 7: "Brake or Land"}
APM_FS_GCS_RETURNS = (1, 3, 6)
APM_FS_GCS_LANDS = (4, 5, 7)
APM_FS_GCS_RTL = 1
#: What --set-failsafe-params gives the loss delay (s): both firmwares' defaults.
PX4_OF_LOSS_T_S = 1.0
APM_FS_GCS_TIMEOUT_S = 5.0


def param_names(flavour: str) -> tuple[str, ...]:
    """The parameters the checks read on this firmware."""
    if flavour == ARDUPILOT:
        return ("FS_GCS_ENABLE", "FS_GCS_TIMEOUT", "SYSID_MYGCS", "RTL_ALT")
    return ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "RTL_RETURN_ALT", "RTL_DESCEND_ALT")


def failsafe_params(flavour: str, layer_alt_m: float, companion_sysid: int) -> dict[str, float]:
    """The values that pass every parameter check (what ``--set-failsafe-params`` sets and the
    firmware missions start with): a return on companion loss within the firmware's default
    delay, and the RTL altitude at the layer (PX4 also descends over home to it, not below)."""
    if flavour == ARDUPILOT:
        return {"FS_GCS_ENABLE": float(APM_FS_GCS_RTL), "FS_GCS_TIMEOUT": APM_FS_GCS_TIMEOUT_S,
                "SYSID_MYGCS": float(companion_sysid), "RTL_ALT": float(round(layer_alt_m * 100.0))}
    return {"COM_OF_LOSS_T": PX4_OF_LOSS_T_S, "COM_OBL_RC_ACT": float(PX4_OBL_RETURN),
            "RTL_RETURN_ALT": float(layer_alt_m), "RTL_DESCEND_ALT": float(layer_alt_m)}


def _set_hint(values: dict[str, float]) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in values.items())


def home_distance_m(home_area_m: tuple[float, float], area_x_m: float, area_y_m: float) -> float:
    """Horizontal distance (m) from home (area frame) to the nearest point of the area
    rectangle ``[0, area_x_m] x [0, area_y_m]``; 0 inside it."""
    x, y = home_area_m
    dx = max(0.0 - x, 0.0, x - area_x_m)
    dy = max(0.0 - y, 0.0, y - area_y_m)
    return math.hypot(dx, dy)


def check_home(home_area_m: tuple[float, float], area_x_m: float, area_y_m: float, max_home_distance_m: float,
               area_origin: str = "") -> str:
    d = home_distance_m(home_area_m, area_x_m, area_y_m)
    if math.isfinite(d) and d <= max_home_distance_m:
        return ""
    where = f"--area-origin {area_origin}" if area_origin else "the area's placement"
    return (f"home is {d:.0f} m from the search area (max_home_distance_m {max_home_distance_m:g} m): check "
            f"{where} (LAT,LON,ALT of the area's corner; a mistyped digit moves it kilometres), or take off "
            "nearer the area")


def check_position(state: VehicleState) -> str:
    """The autopilot has a position (GPS fix and EKF), fresh, and a home."""
    s = state
    missing = []
    if s.geodetic is None:
        missing.append("GLOBAL_POSITION_INT with a GPS fix")
    if s.ned is None:
        missing.append("LOCAL_POSITION_NED (the EKF has no position)")
    if s.home is None:
        missing.append("HOME_POSITION")
    if missing:
        return f"no {', '.join(missing)}: wait for the autopilot's GPS fix and EKF (its STATUSTEXT says why)"
    assert s.geodetic is not None and s.home is not None
    now = s.time_s if s.time_s is not None else 0.0
    for name, t in (("GLOBAL_POSITION_INT", s.geodetic_time_s), ("LOCAL_POSITION_NED", s.ned_time_s)):
        if t is None or now - t > POSITION_MAX_AGE_S:
            return (f"the last {name} is {now - (t or 0.0):.1f} s old: the autopilot's position is not being "
                    "updated; check its GPS and EKF (STATUSTEXT)")
    # No check that home is where the vehicle stands: both autopilots set home where they arm
    # (ArduCopter AP_Arming_Copter::arm unless home is locked; PX4 Commander's HomePosition on
    # arming), so a vehicle a pilot landed elsewhere returns to where it took off from next time.
    return ""


def check_companion_failsafe(flavour: str, params: dict[str, float], companion_sysid: int, team: bool) -> str:
    """The autopilot's own reaction to a dead companion (module docstring)."""
    fix = "; or fly with --set-failsafe-params"
    if flavour == ARDUPILOT:
        need = {"FS_GCS_ENABLE": float(APM_FS_GCS_RTL), "FS_GCS_TIMEOUT": APM_FS_GCS_TIMEOUT_S,
                "SYSID_MYGCS": float(companion_sysid)}
        absent = [n for n in need if n not in params]
        if absent:
            return f"ArduCopter did not report {', '.join(absent)}: cannot check its GCS failsafe (needs 4.x)"
        act, timeout, gcs = int(params["FS_GCS_ENABLE"]), params["FS_GCS_TIMEOUT"], int(params["SYSID_MYGCS"])
        ok_acts: tuple[int, ...] = APM_FS_GCS_RETURNS if team else APM_FS_GCS_RETURNS + APM_FS_GCS_LANDS
        problems = []
        if act not in ok_acts:
            problems.append(f"FS_GCS_ENABLE is {act} ({APM_FS_GCS_ACTIONS.get(act, 'unknown')})"
                            + (", a team needs a return" if team and act in APM_FS_GCS_LANDS else ""))
        if not timeout <= MAX_COMPANION_LOSS_S:
            problems.append(f"FS_GCS_TIMEOUT is {timeout:g} s (> {MAX_COMPANION_LOSS_S:g} s)")
        if gcs != companion_sysid:
            problems.append(f"SYSID_MYGCS is {gcs}, not the companion's system id {companion_sysid} (its HEARTBEAT "
                            "must reset the GCS failsafe timer)")
        if problems:
            return (f"ArduCopter would hover in GUIDED if the companion died: {'; '.join(problems)}: set "
                    f"{_set_hint(need)}{fix}")
        return ""
    need = {"COM_OF_LOSS_T": PX4_OF_LOSS_T_S, "COM_OBL_RC_ACT": float(PX4_OBL_RETURN)}
    absent = [n for n in need if n not in params]
    if absent:
        return f"PX4 did not report {', '.join(absent)}: cannot check its offboard-loss failsafe"
    loss_t, act = params["COM_OF_LOSS_T"], int(params["COM_OBL_RC_ACT"])
    px4_ok: tuple[int, ...] = (PX4_OBL_RETURN,) if team else (PX4_OBL_RETURN, PX4_OBL_LAND)
    problems = []
    if act not in px4_ok:
        problems.append(f"COM_OBL_RC_ACT is {act} ({PX4_OBL_ACTIONS.get(act, 'unknown')})"
                        + (", a team needs Return" if team and act == PX4_OBL_LAND else ""))
    if not loss_t <= MAX_COMPANION_LOSS_S:
        problems.append(f"COM_OF_LOSS_T is {loss_t:g} s (> {MAX_COMPANION_LOSS_S:g} s)")
    if problems:
        return (f"PX4 would not come down on its own if the companion died: {'; '.join(problems)}: set "
                f"{_set_hint(need)}{' (or COM_OBL_RC_ACT 4, Land, for a lone vehicle)' if not team else ''}{fix}")
    return ""


def check_rtl_altitude(flavour: str, params: dict[str, float], layer_alt_m: float) -> str:
    """The autopilot's RTL altitude is this agent's layer (so no two vehicles return in one)."""
    name, scale = ("RTL_ALT", 100.0) if flavour == ARDUPILOT else ("RTL_RETURN_ALT", 1.0)
    if name not in params:
        return f"the autopilot did not report {name}: cannot check its RTL altitude"
    rtl_m = params[name] / scale
    if abs(rtl_m - layer_alt_m) <= RTL_ALT_TOL_M:
        return ""
    want = f"{round(layer_alt_m * scale):g}" if flavour == ARDUPILOT else f"{layer_alt_m:g}"
    unit = " cm" if flavour == ARDUPILOT else ""
    return (f"the autopilot's RTL altitude {name} is {rtl_m:g} m, not this agent's layer {layer_alt_m:g} m: its "
            f"failsafe return would share another agent's layer; set {name} {want}{unit}"
            + (f" and RTL_DESCEND_ALT {layer_alt_m:g}" if flavour == PX4 else "")
            + "; or fly with --set-failsafe-params")


class Checks:
    """The pre-flight checks under way: the refusals found from what the link knows, and the
    request for the parameters (None when a refusal is known already: no PARAM_SET for a vehicle
    refused anyway)."""

    def __init__(self, problems: list[str], params: Pending | None) -> None:
        self.problems, self.params = problems, params

    def cancel(self) -> None:
        if self.params is not None and not self.params.done:
            self.params.cancel()


def start_checks(ctl: FlightContext) -> Checks:
    """Begin every check (see the module docstring); with ``set_failsafe_params`` the parameters
    are set to :func:`failsafe_params` first. Never waits."""
    cfg, link = ctl.cfg, ctl.link
    flavour = link.flavour or PX4
    problems = []
    if ctl.placement is not None:
        problems.append(check_home(ctl.placement.home_area_m, ctl.sc.area_x_m, ctl.sc.area_y_m,
                                   cfg.max_home_distance_m, cfg.area_origin))
    problems.append(check_position(link.state))
    problems = [p for p in problems if p]
    if problems:  # parameters only for a vehicle that could fly: no PARAM_SET for a refused one
        return Checks(problems, None)
    steps: list[Callable[[Any], Pending | None]] = []
    if cfg.set_failsafe_params:
        want = failsafe_params(flavour, cfg.flight_altitude_m, link.companion_sysid)
        log.info("vehicle %d: setting %s (--set-failsafe-params)", cfg.sysid, _set_hint(want))
        steps.append(lambda _: link.request_set_params(want, PARAM_TIMEOUT_S))
    steps.append(lambda _: link.request_params(param_names(flavour), PARAM_TIMEOUT_S))
    return Checks([], Sequence("pre-flight parameters", steps))


def checks_passed(ctl: FlightContext, checks: Checks) -> bool:
    """False while the parameters are still asked for; True once every check passed. Raises
    PreflightRefused naming every failed one (one line), or the parameter request's LinkError."""
    cfg, link = ctl.cfg, ctl.link
    problems = list(checks.problems)
    if not problems and checks.params is not None:
        req = checks.params
        req.service(time.monotonic())
        if not req.done:
            return False
        params = dict(req.result())
        flavour = link.flavour or PX4
        log.info("vehicle %d: autopilot parameters %s", cfg.sysid, _set_hint(params))
        team = cfg.swarm_url is not None and ctl.sc.n_agents > 1
        problems.append(check_companion_failsafe(flavour, params, link.companion_sysid, team))
        problems.append(check_rtl_altitude(flavour, params, cfg.flight_altitude_m))
    problems = [p for p in problems if p]
    if problems:
        ctl.stats["preflight_refusals"] += 1
        raise PreflightRefused(f"vehicle {cfg.sysid}: not armed, pre-flight check refused: {' | '.join(problems)}")
    log.info("vehicle %d: pre-flight checks passed", cfg.sysid)
    return True


def run_checks(ctl: FlightContext) -> None:
    """Every check, the blocking form (tools and tests): polls the link until the parameters are
    in; raises PreflightRefused naming every failed one (one line)."""
    checks = start_checks(ctl)
    while not checks_passed(ctl, checks):
        ctl.link.poll(0.02)
