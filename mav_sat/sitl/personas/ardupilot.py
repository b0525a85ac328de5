"""ArduPilot (ArduCopter) persona: its mode numbers and the rules real clients rely on.

* HEARTBEAT: autopilot MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = the Copter mode number
  (STABILIZE 0, ALT_HOLD 2, GUIDED 4, LOITER 5, RTL 6, LAND 9, POSHOLD 16, BRAKE 17);
  base_mode = CUSTOM | MANUAL_INPUT | STABILIZE (81), + GUIDED_ENABLED outside STABILIZE
  (89), + SAFETY_ARMED (209 / 217).
* Boots in STABILIZE. ArduCopter skips its RC throttle checks only for MAVLink arming in
  GUIDED (and AUTO); elsewhere the pilot's throttle stick must be at zero. By default this
  fake's stick is not (``throttle_low`` False), so MAVLink arming is accepted in GUIDED only
  and refused in STABILIZE, ALT_HOLD, LOITER, POSHOLD ("Throttle too high"): a client must
  switch to GUIDED first. With ``throttle_low`` (``--apm-throttle-low``; ArduCopter SITL's RC
  throttle rests at its minimum) those modes arm too.
* A position target without a yaw turns the nose toward the target (WP_YAW_BEHAVIOR 2, the
  default: a body-mounted sensor rotates with it) when it is more than 0.5 m away.
* NAV_TAKEOFF needs GUIDED, armed, landed; ``param7`` is the altitude above home (NaN or
  <= 0: MIS_TAKEOFF_ALT). In GUIDED every valid position target is flown and held (no
  stream needed); leaving GUIDED for BRAKE or LOITER holds where the vehicle stops.
* LAND descends and disarms on touchdown (staying in LAND); RTL climbs to RTL_ALT, flies
  home and lands. Armed on the ground without a takeoff for DISARM_DELAY s: disarm.
* DO_REPOSITION (COMMAND_INT / COMMAND_LONG 192, MAVProxy's ``guided``) flies to a global
  position in GUIDED (the PX4 persona: switches to HOLD and flies there).
* GCS failsafe, as ``Copter::failsafe_gcs_check``: once a HEARTBEAT came from system
  SYSID_MYGCS (any component), FS_GCS_TIMEOUT s without one (both clocks) trigger
  FS_GCS_ENABLE's action while armed: 1, 3, 6 RTL; 4, 5, 7 LAND; on the ground it disarms.
  This fake starts with FS_GCS_ENABLE 1 and SYSID_MYGCS = its own sysid (the companion's, which
  speaks as the vehicle's system), RTL_ALT at the vehicle's layer: what the controller's
  pre-flight check asks for (a stock ArduCopter has FS_GCS_ENABLE 0, SYSID_MYGCS 255).

Imports: ``mav_sat.sitl.personas.base`` and ``mav_sat.sitl.dynamics`` only.
"""

from __future__ import annotations

import math

from mav_sat.sitl.personas.base import (
    ACCEPTED,
    CMD_ARM_DISARM,
    CMD_DO_SET_MODE,
    CMD_NAV_LAND,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    DENIED,
    FAILED,
    FLAG_CUSTOM_MODE_ENABLED,
    FLAG_GUIDED_ENABLED,
    FLAG_MANUAL_INPUT_ENABLED,
    FLAG_SAFETY_ARMED,
    FLAG_STABILIZE_ENABLED,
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

STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND, POSHOLD, BRAKE = 0, 2, 4, 5, 6, 9, 16, 17
MODE_NAMES = {STABILIZE: "STABILIZE", ALT_HOLD: "ALT_HOLD", GUIDED: "GUIDED", LOITER: "LOITER",
              RTL: "RTL", LAND: "LAND", POSHOLD: "POSHOLD", BRAKE: "BRAKE"}
#: Modes MAVLink arming is accepted in: with the throttle stick above zero, and at zero.
ARMABLE = (GUIDED,)
ARMABLE_THROTTLE_LOW = (STABILIZE, ALT_HOLD, GUIDED, LOITER, POSHOLD)
#: Targets nearer than this (m) do not turn the nose (as ArduCopter's auto-yaw).
YAW_TOWARD_MIN_M = 0.5
HOLDING = (STABILIZE, ALT_HOLD, LOITER, POSHOLD, BRAKE)
#: FS_GCS_ENABLE values that return (RTL, SmartRTL or RTL, DO_LAND_START or RTL); the other
#: non-zero ones land (this fake has no SmartRTL path or mission: RTL and LAND stand in).
FS_GCS_RETURNS = (1, 3, 6)
INT8, INT16, INT32 = 2, 4, 6  # MAV_PARAM_TYPE


class ArduPilotPersona(Persona):
    autopilot_type = 3  # MAV_AUTOPILOT_ARDUPILOTMEGA
    name = "ardupilot"
    #: The pilot's throttle stick is at zero (see the module docstring).
    throttle_low = False

    def default_params(self) -> dict[str, Param]:
        return {
            "MIS_TAKEOFF_ALT": Param(2.5, 0.0, 80.0),
            "PILOT_TKOFF_ALT": Param(0.0, 0.0, 1000.0),
            "DISARM_DELAY": Param(10.0, 0.0, 127.0),
            "RTL_ALT": Param(1500.0, 30.0, 300000.0, mav_type=INT32),  # cm, as ArduCopter
            "SYSID_THISMAV": Param(float(self.v.index + 1), 1.0, 255.0, mav_type=INT16),
            "SYSID_MYGCS": Param(float(self.v.index + 1), 1.0, 255.0, mav_type=INT16),
            "FS_GCS_ENABLE": Param(1.0, 0.0, 7.0, mav_type=INT8),
            "FS_GCS_TIMEOUT": Param(5.0, 2.0, 120.0),
        }

    def configure_layer(self, rtl_alt_m: float) -> None:
        self.params["RTL_ALT"].value = float(round(rtl_alt_m * 100.0))

    #: Last HEARTBEAT from system SYSID_MYGCS (None: never, so no GCS failsafe).
    gcs_seen_at: Now | None = None
    gcs_failsafe = False

    def on_heartbeat(self, sysid: int, now: Now) -> None:
        if sysid == int(self.param("SYSID_MYGCS")):
            self.gcs_seen_at = now
            if self.gcs_failsafe:
                self.gcs_failsafe = False
                self.text("GCS Failsafe Cleared", SEV_WARNING)

    def _check_gcs_failsafe(self, now: Now) -> None:
        act = int(self.param("FS_GCS_ENABLE"))
        if act == 0 or self.gcs_seen_at is None or self.gcs_failsafe:
            return
        if not both_elapsed(self.gcs_seen_at, now, self.param("FS_GCS_TIMEOUT")):
            return
        self.gcs_failsafe = True
        v = self.v
        if not v.armed:
            self.text("GCS Failsafe", SEV_WARNING)
        elif v.on_ground:
            self.text("GCS Failsafe - Disarming", SEV_WARNING)
            self.do_disarm("GCS failsafe", now)
        else:
            self.text("GCS Failsafe", SEV_WARNING)
            self.set_mode(RTL if act in FS_GCS_RETURNS else LAND, now)

    def boot_mode(self) -> int:
        return STABILIZE

    def mode_name(self) -> str:
        return MODE_NAMES.get(self.mode, str(self.mode))

    def base_mode(self) -> int:
        m = FLAG_CUSTOM_MODE_ENABLED | FLAG_MANUAL_INPUT_ENABLED | FLAG_STABILIZE_ENABLED
        if self.mode != STABILIZE:
            m |= FLAG_GUIDED_ENABLED
        if self.v.armed:
            m |= FLAG_SAFETY_ARMED
        return m

    def offboard_active(self) -> bool:
        return self.mode == GUIDED

    def rtl_return_alt(self) -> float:
        return self.param("RTL_ALT") / 100.0

    def set_mode(self, mode: int, now: Now) -> int:
        if mode not in MODE_NAMES:
            return DENIED
        v = self.v
        if mode == RTL and v.on_ground:
            return DENIED
        if mode == self.mode:
            return ACCEPTED
        self.mode = mode
        if mode == LAND:
            v.land()
        elif mode == RTL:
            self.start_rtl()
        elif not v.on_ground:  # GUIDED and the holding modes: stop where we are
            v.hold()
        return ACCEPTED

    def command(self, cmd: int, p: tuple[float, ...], now: Now) -> int:
        v = self.v
        if cmd == CMD_ARM_DISARM:
            if p[0] == 1.0:
                if self.mode not in (ARMABLE_THROTTLE_LOW if self.throttle_low else ARMABLE):
                    why = "Throttle too high" if self.mode in ARMABLE_THROTTLE_LOW else "Mode not armable"
                    self.text(f"Arm: {why}")
                    return FAILED
                return self.do_arm(now)
            if p[0] == 0.0:
                return self.do_disarm("forced" if p[1] == FORCE_MAGIC else "", now)
            return DENIED
        if cmd == CMD_DO_SET_MODE:
            if not has_flag(p[0], FLAG_CUSTOM_MODE_ENABLED) or not (0 <= p[1] <= 255):
                return UNSUPPORTED
            return self.set_mode(int(p[1]), now)
        if cmd == CMD_NAV_TAKEOFF:
            if self.mode != GUIDED or not v.armed or not v.on_ground:
                return FAILED
            alt = p[6]
            if math.isnan(alt) or alt <= 0:
                alt = self.param("MIS_TAKEOFF_ALT")
            if not (0.5 <= alt <= v.limits.max_alt_m):
                return DENIED
            v.takeoff(alt)
            return ACCEPTED
        if cmd == CMD_NAV_LAND:
            return self.set_mode(LAND, now)
        if cmd == CMD_NAV_RETURN_TO_LAUNCH:
            return self.set_mode(RTL, now)
        return UNSUPPORTED

    def reposition(self, sp: Setpoint, now: Now) -> int:
        """DO_REPOSITION: fly to ``sp`` (a position) if in GUIDED and airborne."""
        if self.mode != GUIDED or self.v.on_ground:
            return DENIED
        self.on_setpoint(sp, now)
        return ACCEPTED

    def on_setpoint(self, sp: Setpoint, now: Now) -> None:
        self.last_setpoint = sp
        self.last_setpoint_at = now
        if self.mode == GUIDED and not self.v.on_ground and self.v.armed:
            if sp.kind == "position" and sp.yaw_rad is None:
                dx, dy = sp.a - self.v.x, sp.b - self.v.y
                if math.hypot(dx, dy) > YAW_TOWARD_MIN_M:  # nose toward the new target
                    sp = Setpoint(sp.kind, sp.a, sp.b, sp.c, math.atan2(dx, dy))
                elif self.v.target_yaw is not None:
                    sp = Setpoint(sp.kind, sp.a, sp.b, sp.c, self.v.target_yaw)
            self.apply_setpoint(sp)

    def step(self, now: Now, events: list[str]) -> None:
        v = self.v
        self._check_gcs_failsafe(now)
        if self.mode == RTL:
            self.step_rtl()
        if "touchdown" in events and self.mode in (LAND, RTL):
            self.do_disarm("landed", now)
            if self.mode == RTL:
                self.mode = LAND
        self.step_common(now, events, land_disarm_s=self.param("DISARM_DELAY"),
                         preflight_disarm_s=self.param("DISARM_DELAY"))
        if self.mode in HOLDING and v.landed_state.name == "IN_AIR" and v.control.name == "VELOCITY":
            v.hold()
