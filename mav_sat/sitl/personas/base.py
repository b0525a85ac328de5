"""What both autopilot personas share: the persona interface, setpoints, lenient timers.

A persona turns validated commands and setpoints into vehicle behaviour and reports the
heartbeat fields that encode its flight mode. It never touches sockets or MAVLink bytes
(``mav_sat.sitl.autopilot`` does); results are MAV_RESULT integers and STATUSTEXT lines queued in
``texts``. Subclasses: ``mav_sat.sitl.personas.px4.Px4Persona``, ``mav_sat.sitl.personas.ardupilot.ArduPilotPersona``.

Timers that clients drive at wall-clock rates (setpoint streams, pre-flight auto-disarm) use
:class:`Now` and expire only when *both* the simulated and the wall-clock time have passed,
so a client streaming at 20 Hz wall clock keeps a 50x sped-up vehicle in offboard.

Imports: the standard library and ``mav_sat.sitl.dynamics`` / ``mav_sat.sitl.config`` only.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import ClassVar, Literal

from mav_sat.sitl.dynamics import LandedState, Vehicle

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_CMD
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_REPOSITION = 192
CMD_ARM_DISARM = 400
FORCE_MAGIC = 21196
# MAV_MODE_FLAG
FLAG_CUSTOM_MODE_ENABLED = 1
FLAG_GUIDED_ENABLED = 8
FLAG_STABILIZE_ENABLED = 16
FLAG_MANUAL_INPUT_ENABLED = 64
FLAG_SAFETY_ARMED = 128
# MAV_STATE
STATE_STANDBY, STATE_ACTIVE = 3, 4
# MAV_SEVERITY
SEV_WARNING, SEV_NOTICE, SEV_INFO = 4, 5, 6


@dataclass(frozen=True)
class Now:
    """Current simulated and monotonic wall-clock time (s)."""

    sim_s: float
    wall_s: float


#: Where an RTL is: not in one, climbing to the RTL altitude, flying home, landing.
RtlPhase = Literal["", "climb", "return", "land"]

@dataclass(frozen=True)
class Setpoint:
    """A validated setpoint in the area frame.

    ``kind`` is ``"position"`` (``x_m, y_m, alt_m``) or ``"velocity"`` (``vx, vy, vz_up`` in
    m/s); ``yaw_rad`` is clockwise from north or None to keep the current heading.
    """

    kind: Literal["position", "velocity"]
    a: float
    b: float
    c: float
    yaw_rad: float | None


def has_flag(value: float, flag: int) -> bool:
    """Whether a float command parameter, read as an integer bit field, has ``flag`` set
    (False for NaN, infinite, negative or huge values)."""
    return math.isfinite(value) and 0 <= value < 2 ** 31 and bool(int(value) & flag)


def both_elapsed(since: Now | None, now: Now, seconds: float) -> bool:
    """True when ``seconds`` have passed since ``since`` in simulated AND wall time."""
    if since is None:
        return True
    return now.sim_s - since.sim_s > seconds and now.wall_s - since.wall_s > seconds


@dataclass
class Param:
    """One parameter: REAL32 unless ``mav_type`` says otherwise (values sent as floats)."""

    value: float
    lo: float
    hi: float
    mav_type: int = 9  # MAV_PARAM_TYPE_REAL32


#: MAV_PARAM_TYPE of the integer types -> struct format (UINT8 .. INT32).
PARAM_INT_FORMATS = {1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i"}


def param_to_wire(value: float, mav_type: int, bytewise: bool) -> float:
    """PARAM_VALUE's float for a parameter: an integer cast (ArduPilot) or its bytes copied into
    the float's (PX4, ``bytewise``: INT32 3 is the float whose bits are 0x00000003)."""
    fmt = PARAM_INT_FORMATS.get(mav_type)
    if fmt is None or not bytewise:
        return float(value)
    return float(struct.unpack("<f", struct.pack(fmt, int(value)).ljust(4, b"\x00"))[0])


def param_from_wire(value: float, mav_type: int, bytewise: bool) -> float:
    """The inverse of :func:`param_to_wire` (a PARAM_SET's value; NaN stays NaN for floats)."""
    fmt = PARAM_INT_FORMATS.get(mav_type)
    if fmt is None or not bytewise:
        return float(value)
    return float(struct.unpack(fmt, struct.pack("<f", value)[:struct.calcsize(fmt)])[0])


class Persona:
    """Base class: rules common to both personas.

    Args:
        vehicle: The vehicle this persona flies.
        setpoint_timeout_s: Loss time of an offboard/guided setpoint stream (s).
    """

    autopilot_type: ClassVar[int] = 0
    name: ClassVar[str] = "base"
    #: Integer parameters travel bytewise in PARAM_VALUE's float (PX4) rather than cast (ArduPilot).
    params_bytewise: ClassVar[bool] = False

    def __init__(self, vehicle: Vehicle, setpoint_timeout_s: float) -> None:
        self.v = vehicle
        self.setpoint_timeout_s = setpoint_timeout_s
        self.texts: list[tuple[int, str]] = []
        self.params: dict[str, Param] = self.default_params()
        self.last_setpoint: Setpoint | None = None
        self.last_setpoint_at: Now | None = None
        self.armed_on_ground_at: Now | None = None
        self.touchdown_at: float | None = None
        self.rtl_phase: RtlPhase = ""
        self.rtl_alt_m = 0.0
        self.mode = self.boot_mode()
        self.mode_changed = False
        #: Arming is refused (TEMPORARILY_REJECTED) for this long (simulated s) after boot and
        #: after each disarm, as PX4's pre-flight checks do (``--arm-refuse-s``; 0: never).
        self.arm_refuse_s = 0.0
        self.refuse_arm_until_s = 0.0

    # -- to be provided by personas ------------------------------------------------------
    def default_params(self) -> dict[str, Param]:
        return {}

    def configure_layer(self, rtl_alt_m: float) -> None:
        """Start with the RTL altitude at this vehicle's layer (m above home), as a firmware
        mission configures each real vehicle (``mav_sat.experiments.harness.mission.real``)."""

    def boot_mode(self) -> int:
        raise NotImplementedError

    def on_heartbeat(self, sysid: int, now: Now) -> None:
        """A HEARTBEAT from another system (a ground station, a companion) came."""

    def mode_name(self) -> str:
        raise NotImplementedError

    def custom_mode(self) -> int:
        return self.mode

    def base_mode(self) -> int:
        raise NotImplementedError

    def command(self, cmd: int, p: tuple[float, ...], now: Now) -> int:
        raise NotImplementedError

    def offboard_active(self) -> bool:
        """Whether the vehicle flies external setpoints now (PX4 OFFBOARD, ArduPilot GUIDED)."""
        raise NotImplementedError

    def on_setpoint(self, sp: Setpoint, now: Now) -> None:
        raise NotImplementedError

    def reposition(self, sp: Setpoint, now: Now) -> int:
        """DO_REPOSITION to a validated global position; returns a MAV_RESULT."""
        raise NotImplementedError

    def step(self, now: Now, events: list[str]) -> None:
        raise NotImplementedError

    # -- shared helpers ------------------------------------------------------------------
    def system_status(self) -> int:
        return STATE_ACTIVE if self.v.armed and not self.v.on_ground else STATE_STANDBY

    def text(self, text: str, severity: int = SEV_INFO) -> None:
        self.texts.append((severity, text))

    def param(self, name: str) -> float:
        return self.params[name].value

    def set_param(self, name: str, value: float) -> bool:
        """Set a known parameter if finite and in range; returns whether it changed."""
        p = self.params.get(name)
        if p is None or not math.isfinite(value) or not (p.lo <= value <= p.hi):
            return False
        p.value = float(value)
        return True

    def apply_setpoint(self, sp: Setpoint) -> None:
        if sp.kind == "position":
            self.v.goto(sp.a, sp.b, sp.c, sp.yaw_rad)
        else:
            self.v.set_velocity(sp.a, sp.b, sp.c, sp.yaw_rad)
        if self.v.on_ground and self.v.armed and (sp.kind == "velocity" and sp.c > 0
                                                  or sp.kind == "position" and sp.c > 0.3):
            self.v.landed_state = LandedState.TAKEOFF

    def setpoint_fresh(self, now: Now, within_s: float) -> bool:
        """A setpoint came within ``within_s`` in simulated OR wall time."""
        return self.last_setpoint_at is not None and not both_elapsed(self.last_setpoint_at, now, within_s)

    def refuse_arming_for(self, seconds: float) -> None:
        """Refuse arming for the first ``seconds`` simulated s from boot and after each disarm."""
        self.arm_refuse_s = self.refuse_arm_until_s = float(seconds)

    def do_arm(self, now: Now) -> int:
        if self.v.armed:
            return ACCEPTED
        if not self.v.on_ground:
            return DENIED
        if now.sim_s < self.refuse_arm_until_s:
            self.text("Arming denied: pre-flight checks not passed yet", SEV_WARNING)
            return TEMPORARILY_REJECTED
        self.v.arm()
        self.armed_on_ground_at = now
        self.text("Arming motors")
        return ACCEPTED

    def do_disarm(self, reason: str = "", now: Now | None = None) -> int:
        if not self.v.armed:
            return ACCEPTED
        if not self.v.on_ground:
            self.text("Disarming denied: vehicle in air", SEV_WARNING)
            return DENIED
        self.v.disarm()
        if now is not None:
            self.refuse_arm_until_s = now.sim_s + self.arm_refuse_s
        self.armed_on_ground_at = None
        self.touchdown_at = None
        self.text("Disarming motors" + (f" ({reason})" if reason else ""))
        return ACCEPTED

    def start_rtl(self) -> None:
        """Climb to at least RTL altitude, fly home, land."""
        self.rtl_alt_m = max(self.v.alt, self.rtl_return_alt())
        self.rtl_phase = "climb"
        self.v.goto(self.v.x, self.v.y, self.rtl_alt_m, None)

    def rtl_return_alt(self) -> float:
        return 15.0

    def step_rtl(self) -> None:
        v = self.v
        if self.rtl_phase == "climb" and v.alt >= self.rtl_alt_m - 0.2:
            self.rtl_phase = "return"
            v.goto(v.home_xy[0], v.home_xy[1], self.rtl_alt_m, None)
        elif (self.rtl_phase == "return" and math.hypot(v.x - v.home_xy[0], v.y - v.home_xy[1]) < 0.3
              and math.hypot(v.vx, v.vy) < 0.3):  # stopped over home (the vehicle lags and overshoots a little)
            self.rtl_phase = "land"
            v.land()

    def step_common(self, now: Now, events: list[str], land_disarm_s: float, preflight_disarm_s: float) -> None:
        """Auto-disarm after touchdown and when armed on the ground without taking off."""
        v = self.v
        if "touchdown" in events:
            self.touchdown_at = now.sim_s
            self.armed_on_ground_at = now
            self.text("Landing detected")
        if not v.armed:
            return
        if v.on_ground and self.touchdown_at is not None and now.sim_s - self.touchdown_at >= land_disarm_s:
            self.do_disarm("auto-disarm after landing", now)
        elif (v.on_ground and v.control.name in ("IDLE", "POSITION") and v.target_alt <= 0.3
              and both_elapsed(self.armed_on_ground_at, now, preflight_disarm_s)):
            self.do_disarm("auto-disarm: no takeoff", now)
        if not v.on_ground:
            self.armed_on_ground_at = None
            self.touchdown_at = None
