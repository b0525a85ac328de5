"""PX4 persona: PX4's mode encoding and the rules real clients (mavsdk) rely on.

* HEARTBEAT: autopilot MAV_AUTOPILOT_PX4, base_mode CUSTOM_MODE_ENABLED (+ SAFETY_ARMED),
  custom_mode ``main << 16 | sub << 24`` (OFFBOARD 393216, HOLD 50593792, ...).
* Boots in HOLD. DO_SET_MODE ``p1 & 1``, ``p2`` = main mode, ``p3`` = sub mode.
* OFFBOARD is refused (DENIED) without a setpoint in the last 0.5 s (simulated or wall
  time); when the stream stops for COM_OF_LOSS_T (``setpoint_timeout_s``, both clocks) it
  takes COM_OBL_RC_ACT's action, as PX4's offboard-loss failsafe: 3 Return (this fake's
  default: what the controller's pre-flight check asks for), 4 Land, 5 Hold; the others hand
  over to a pilot's sticks, or terminate / disarm: without RC (this fake has none) real PX4
  SIH was seen to land, and so does this fake.
* Parameters: integers travel bytewise in PARAM_VALUE's float, as PX4 sends them
  (COM_OBL_RC_ACT is INT32); RTL_RETURN_ALT and RTL_DESCEND_ALT start at the vehicle's layer.
* NAV_TAKEOFF climbs to ``param7`` (AMSL, as PX4) or, when NaN, to MIS_TAKEOFF_ALT above home,
  then HOLD. NAV_LAND lands; auto-disarm COM_DISARM_LAND s after touchdown, and
  COM_DISARM_PRFLT s after arming without a takeoff.

Imports: ``mav_sat.sitl.personas.base`` and ``mav_sat.sitl.dynamics`` only.
"""

from __future__ import annotations

import math

from mav_sat.sitl.dynamics import LandedState
from mav_sat.sitl.personas.base import (
    ACCEPTED,
    CMD_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_NAV_LAND,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    DENIED,
    FLAG_CUSTOM_MODE_ENABLED,
    FLAG_SAFETY_ARMED,
    FORCE_MAGIC,
    SEV_WARNING,
    UNSUPPORTED,
    Now,
    Param,
    Persona,
    Setpoint,
    both_elapsed,
    has_flag,
)


def px4_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode: ``main << 16 | sub << 24``."""
    return (main << 16) | (sub << 24)


POSCTL = px4_mode(3)
OFFBOARD = px4_mode(6)
READY = px4_mode(4, 1)
TAKEOFF = px4_mode(4, 2)
HOLD = px4_mode(4, 3)
MISSION = px4_mode(4, 4)
RTL = px4_mode(4, 5)
LAND = px4_mode(4, 6)

MODE_NAMES = {POSCTL: "POSCTL", OFFBOARD: "OFFBOARD", READY: "READY", TAKEOFF: "TAKEOFF",
              HOLD: "HOLD", MISSION: "MISSION", RTL: "RTL", LAND: "LAND"}
#: Modes DO_SET_MODE may select (MISSION needs a mission this sitl does not have).
SELECTABLE = (POSCTL, OFFBOARD, HOLD, RTL, LAND, TAKEOFF)
OFFBOARD_FRESH_S = 0.5


#: COM_OBL_RC_ACT values (PX4's offboard_loss_failsafe_mode).
OBL_RETURN, OBL_LAND, OBL_HOLD = 3, 4, 5
INT32 = 6  # MAV_PARAM_TYPE_INT32


class Px4Persona(Persona):
    autopilot_type = 12  # MAV_AUTOPILOT_PX4
    name = "px4"
    params_bytewise = True

    def default_params(self) -> dict[str, Param]:
        return {
            "MIS_TAKEOFF_ALT": Param(2.5, 0.0, 80.0),
            "COM_DISARM_LAND": Param(2.0, -1.0, 20.0),
            "COM_DISARM_PRFLT": Param(10.0, -1.0, 30.0),
            "RTL_RETURN_ALT": Param(30.0, 0.0, 150.0),
            "RTL_DESCEND_ALT": Param(30.0, 2.0, 100.0),
            "COM_OF_LOSS_T": Param(self.setpoint_timeout_s, 0.0, 60.0),
            "COM_OBL_RC_ACT": Param(float(OBL_RETURN), 0.0, 7.0, mav_type=INT32),
        }

    def configure_layer(self, rtl_alt_m: float) -> None:
        self.params["RTL_RETURN_ALT"].value = float(rtl_alt_m)
        self.params["RTL_DESCEND_ALT"].value = float(rtl_alt_m)

    def boot_mode(self) -> int:
        return HOLD

    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, str(self.mode))

    def base_mode(self) -> int:
        return FLAG_CUSTOM_MODE_ENABLED | (FLAG_SAFETY_ARMED if self.v.armed else 0)

    def offboard_active(self) -> bool:
        return self.mode == OFFBOARD

    def rtl_return_alt(self) -> float:
        return self.param("RTL_RETURN_ALT")

    def set_mode(self, mode: int, now: Now) -> int:
        if mode not in SELECTABLE:
            return DENIED
        if mode == self.mode:
            return ACCEPTED
        v = self.v
        if mode == OFFBOARD:
            if self.last_setpoint is None or not self.setpoint_fresh(now, OFFBOARD_FRESH_S):
                self.text("Switching to Offboard rejected: no setpoint stream", SEV_WARNING)
                return DENIED
            self.apply_setpoint(self.last_setpoint)
        elif mode == TAKEOFF:
            if not v.armed or not v.on_ground:
                return DENIED
            v.takeoff(self.param("MIS_TAKEOFF_ALT"))
        elif mode == LAND:
            v.land()
        elif mode == RTL:
            if v.on_ground:
                return DENIED
            self.start_rtl()
        elif not v.on_ground:  # HOLD, POSCTL (no sticks: holds position)
            v.hold()
        self.mode = mode
        return ACCEPTED

    def command(self, cmd: int, p: tuple[float, ...], now: Now) -> int:
        v = self.v
        if cmd == CMD_ARM_DISARM:
            if p[0] == 1.0:
                if self.mode not in (HOLD, POSCTL, OFFBOARD, READY, TAKEOFF):
                    return DENIED
                return self.do_arm(now)
            if p[0] == 0.0:
                return self.do_disarm("forced" if p[1] == FORCE_MAGIC else "", now)
            return DENIED
        if cmd == CMD_DO_SET_MODE:
            if not has_flag(p[0], FLAG_CUSTOM_MODE_ENABLED):
                return UNSUPPORTED
            if not (0 <= p[1] <= 255 and 0 <= p[2] <= 255):
                return DENIED
            return self.set_mode(px4_mode(int(p[1]), int(p[2])), now)
        if cmd == CMD_NAV_TAKEOFF:
            if not v.armed or not v.on_ground:
                return DENIED
            home_amsl = self.home_amsl_m
            if math.isnan(p[6]):
                alt = self.param("MIS_TAKEOFF_ALT")
            elif p[6] - home_amsl < 1.0 or p[6] - home_amsl > v.limits.max_alt_m:
                return DENIED
            else:
                alt = p[6] - home_amsl
            v.takeoff(alt)
            self.mode = TAKEOFF
            return ACCEPTED
        if cmd == CMD_NAV_LAND:
            v.land()
            self.mode = LAND
            return ACCEPTED
        if cmd == CMD_NAV_RETURN_TO_LAUNCH:
            return self.set_mode(RTL, now)
        return UNSUPPORTED

    def reposition(self, sp: Setpoint, now: Now) -> int:
        """DO_REPOSITION (mavsdk's goto_location): switch to HOLD and fly to ``sp``, airborne only."""
        if not self.v.armed or self.v.on_ground:
            return DENIED
        self.mode = HOLD
        self.v.goto(sp.a, sp.b, sp.c, sp.yaw_rad)
        return ACCEPTED

    def on_setpoint(self, sp: Setpoint, now: Now) -> None:
        self.last_setpoint = sp
        self.last_setpoint_at = now
        if self.mode == OFFBOARD:
            self.apply_setpoint(sp)

    def step(self, now: Now, events: list[str]) -> None:
        v = self.v
        if "takeoff_done" in events and self.mode == TAKEOFF:
            self.mode = HOLD
            v.hold()
        if self.mode == OFFBOARD and both_elapsed(self.last_setpoint_at, now, self.param("COM_OF_LOSS_T")):
            self._offboard_lost()
        if self.mode == RTL:
            self.step_rtl()
            if v.landed_state == LandedState.ON_GROUND and self.rtl_phase == "land":
                self.mode = LAND
        was_armed = v.armed
        self.step_common(now, events, self.param("COM_DISARM_LAND"), self.param("COM_DISARM_PRFLT"))
        if was_armed and not v.armed and self.mode in (LAND, RTL, TAKEOFF):
            self.mode = HOLD  # ready to be armed again

    def _offboard_lost(self) -> None:
        """PX4's offboard-loss failsafe: COM_OBL_RC_ACT's action (module docstring)."""
        v, act = self.v, int(self.param("COM_OBL_RC_ACT"))
        if act == OBL_RETURN and not v.on_ground:
            self.mode = RTL
            self.start_rtl()
            self.text("Failsafe: offboard setpoints lost, switching to Return", SEV_WARNING)
        elif act == OBL_HOLD or v.on_ground:
            self.mode = HOLD
            if not v.on_ground:
                v.hold()
            self.text("Failsafe: offboard setpoints lost, switching to Hold", SEV_WARNING)
        else:
            self.mode = LAND
            v.land()
            self.text("Failsafe: offboard setpoints lost, switching to Land", SEV_WARNING)

    #: Set by the autopilot: home altitude AMSL (m), for NAV_TAKEOFF's AMSL param7.
    home_amsl_m: float = 0.0
