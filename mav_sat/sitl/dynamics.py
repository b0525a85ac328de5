"""One simulated vehicle: point-mass dynamics and the flight state shared by both personas.

State is kept in the area frame (``x`` east, ``y`` north, ``alt`` up, metres; velocities in
m/s). The persona (PX4 or ArduPilot) decides *what* the vehicle should do (modes, command
rules); this module only knows *how* it moves:

* horizontally like PX4's multicopter position controller with its default parameters: a
  position target gives a desired velocity ``v_des = k_p e`` (``e`` the position error,
  ``|v_des| <= v_max``; MPC_XY_P 0.95, MPC_XY_VEL_MAX 12 m/s), a velocity target gives
  ``v_des`` directly (clamped to ``v_max``); the velocity follows ``v_des`` through a first-order
  response of time constant ``tau`` whose acceleration is limited to ``a_max`` (MPC_ACC_HOR
  3 m/s^2) and whose change of acceleration to ``j_max`` (MPC_JERK_MAX 8 m/s^3). So, as real
  firmware, the vehicle runs about one 1 s decision behind the policy's 3 m moves and
  overshoots a little when it stops from full speed (docs/real-autopilots.md compares the
  arrival error and the overshoot with PX4 SIH and ArduCopter);
* vertically the same with the climb and descent rates; a landing descends at
  ``descent_rate`` and at ``land_speed`` below ``land_slow_alt``;
* the ground is at ``alt = 0``; touching it while landing is a touchdown.

Imports: the standard library and ``mav_sat.sitl.config`` only.
"""

from __future__ import annotations

import math
from enum import IntEnum

from mav_sat.sitl.config import VehicleLimits


class LandedState(IntEnum):
    """MAV_LANDED_STATE values."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Control(IntEnum):
    """What the vehicle's controller is tracking."""

    IDLE = 0       # on the ground, motors off or idle
    POSITION = 1   # hold or fly to target_xy / target_alt
    VELOCITY = 2   # follow target_vel
    LAND = 3       # descend at the landing rates above land_xy


_IDLE, _POSITION, _VELOCITY, _LAND = Control.IDLE, Control.POSITION, Control.VELOCITY, Control.LAND
_ON_GROUND = LandedState.ON_GROUND
TAKEOFF_DONE_TOL_M = 0.1
SNAP_M = 1e-3
SNAP_M_S = 1e-3
YAW_RATE_RAD_S = math.radians(180.0)
#: Share of a_max a long move plans to brake with (the velocity lags its demand by tau, and
#: the acceleration by the jerk limit: braking planned at the full a_max overshoots by metres).
BRAKING_SHARE = 0.7


class Vehicle:
    """Point mass with speed, acceleration, jerk and climb-rate limits.

    Args:
        index: Vehicle index ``i`` (sysid ``i + 1``).
        home_xy: Home in the area frame (m).
        limits: Dynamics limits.
        origin_xy: The EKF origin in the area frame (m): the local NED origin (on the ground);
            home by default.
    """

    def __init__(self, index: int, home_xy: tuple[float, float], limits: VehicleLimits,
                 origin_xy: tuple[float, float] | None = None) -> None:
        self.index = index
        self.home_xy = (float(home_xy[0]), float(home_xy[1]))
        self.origin_xy = self.home_xy if origin_xy is None else (float(origin_xy[0]), float(origin_xy[1]))
        self.limits = limits
        self.x, self.y = self.home_xy
        self.alt = 0.0
        self.vx = self.vy = self.vz = 0.0
        self.ax = self.ay = 0.0  # horizontal acceleration (m/s^2): jerk-limited
        self.yaw_rad = 0.0
        self.armed = False
        self.landed_state = LandedState.ON_GROUND
        self.control = Control.IDLE
        self.target_xy = self.home_xy
        self.target_alt = 0.0
        self.target_vel = (0.0, 0.0, 0.0)
        self.target_yaw: float | None = None

    # -- commands (the persona has checked that they are allowed) -----------------------
    @property
    def on_ground(self) -> bool:
        return self.landed_state == LandedState.ON_GROUND

    def arm(self) -> None:
        self.armed = True

    def disarm(self) -> None:
        self.armed = False
        self.control = Control.IDLE
        self.vx = self.vy = self.vz = 0.0
        self.ax = self.ay = 0.0

    def takeoff(self, alt_m: float) -> None:
        """Climb vertically to ``alt_m`` above home."""
        self.control = Control.POSITION
        self.target_xy = (self.x, self.y)
        self.target_alt = alt_m
        self.landed_state = LandedState.TAKEOFF

    def land(self) -> None:
        """Descend where the vehicle is now until touchdown."""
        self.control = Control.LAND
        self.target_xy = self._braking_point()
        if not self.on_ground:
            self.landed_state = LandedState.LANDING

    def hold(self) -> None:
        """Stop and hold the position reached after braking, at the current altitude."""
        self.control = Control.POSITION
        self.target_xy = self._braking_point()
        self.target_alt = self.alt
        self.target_yaw = None

    def goto(self, x_m: float, y_m: float, alt_m: float, yaw_rad: float | None) -> None:
        """Fly to an area-frame position (m) and hold it."""
        self.control = Control.POSITION
        self.target_xy = (x_m, y_m)
        self.target_alt = alt_m
        self.target_yaw = _wrap(yaw_rad)

    def set_velocity(self, vx_m_s: float, vy_m_s: float, vz_up_m_s: float, yaw_rad: float | None) -> None:
        """Follow an area-frame velocity (m/s, ``vz`` up)."""
        self.control = Control.VELOCITY
        self.target_vel = (vx_m_s, vy_m_s, vz_up_m_s)
        self.target_yaw = _wrap(yaw_rad)

    def _braking_point(self) -> tuple[float, float]:
        speed = math.hypot(self.vx, self.vy)
        if speed < 1e-6:
            return (self.x, self.y)
        stop = speed * speed / (2.0 * self.limits.max_accel_m_s2)
        return (self.x + self.vx / speed * stop, self.y + self.vy / speed * stop)

    # -- dynamics -----------------------------------------------------------------------
    def step(self, dt_s: float) -> list[str]:
        """Advance by ``dt_s``; return events: ``"takeoff_done"``, ``"touchdown"``."""
        control = self.control
        if not self.armed or control == _IDLE:
            self.vx = self.vy = self.vz = 0.0
            self.ax = self.ay = 0.0
            return []
        if self._settled():
            return []
        lim = self.limits
        v_max, k_p = lim.max_speed_m_s, lim.position_gain_1_s
        x, y, alt, vx, vy, vz = self.x, self.y, self.alt, self.vx, self.vy, self.vz
        # horizontal desired velocity
        if control == _VELOCITY:
            vdx, vdy = self.target_vel[0], self.target_vel[1]
        else:
            ex, ey = self.target_xy[0] - x, self.target_xy[1] - y
            d = math.hypot(ex, ey)
            # P on the error, and never faster than a stop at a_max allows: long moves brake in
            # time (the lattice's short steps are P-limited: k_p d < sqrt(2 a_max d) below 6.6 m)
            s = min(k_p * d, math.sqrt(BRAKING_SHARE * 2.0 * lim.max_accel_m_s2 * d))
            vdx, vdy = (ex / d * s, ey / d * s) if d > 1e-9 else (0.0, 0.0)
        s = math.hypot(vdx, vdy)
        if s > v_max:
            vdx, vdy = vdx / s * v_max, vdy / s * v_max
        if self.landed_state == _ON_GROUND and control != _LAND:
            vdx = vdy = 0.0
            self.ax = self.ay = 0.0
        # the velocity follows through a first-order response, acceleration and jerk limited
        adx, ady = (vdx - vx) / lim.velocity_time_constant_s, (vdy - vy) / lim.velocity_time_constant_s
        s = math.hypot(adx, ady)
        if s > lim.max_accel_m_s2:
            adx, ady = adx / s * lim.max_accel_m_s2, ady / s * lim.max_accel_m_s2
        ax, ay = _approach2(self.ax, self.ay, adx, ady, lim.max_jerk_m_s3 * dt_s)
        vx, vy = vx + ax * dt_s, vy + ay * dt_s
        s = math.hypot(vx, vy)
        if s > v_max:  # the lagging acceleration must not carry it past the speed limit
            vx, vy = vx / s * v_max, vy / s * v_max
        self.ax, self.ay = ax, ay
        # vertical desired velocity (up positive)
        if control == _LAND:
            vdz = -(lim.land_speed_m_s if alt <= lim.land_slow_alt_m else lim.descent_rate_m_s)
        elif control == _VELOCITY:
            vdz = self.target_vel[2]
        else:
            ez = self.target_alt - alt
            aez = abs(ez)
            vdz = math.copysign(min(aez * lim.vertical_gain_1_s, math.sqrt(2.0 * lim.vertical_accel_m_s2 * aez)), ez)
        vdz = max(-lim.descent_rate_m_s, min(lim.climb_rate_m_s, vdz))
        dvz_max = lim.vertical_accel_m_s2 * dt_s
        vz += max(-dvz_max, min(dvz_max, vdz - vz))
        x += vx * dt_s
        y += vy * dt_s
        alt += vz * dt_s
        if (control == _POSITION and abs(self.target_xy[0] - x) < SNAP_M
                and abs(self.target_xy[1] - y) < SNAP_M and abs(self.target_alt - alt) < SNAP_M
                and abs(vx) < SNAP_M_S and abs(vy) < SNAP_M_S and abs(vz) < SNAP_M_S):
            # converged: sit exactly on the target (keeps hovering vehicles cheap to simulate)
            x, y = self.target_xy
            alt = self.target_alt
            vx = vy = vz = 0.0
            self.ax = self.ay = 0.0
        self.x, self.y, self.alt, self.vx, self.vy, self.vz = x, y, alt, vx, vy, vz
        if self.target_yaw is not None and self.yaw_rad != self.target_yaw:
            err = (self.target_yaw - self.yaw_rad + math.pi) % (2 * math.pi) - math.pi
            step = YAW_RATE_RAD_S * dt_s
            if abs(err) <= step:
                self.yaw_rad = self.target_yaw
            else:
                self.yaw_rad = (self.yaw_rad + math.copysign(step, err) + math.pi) % (2 * math.pi) - math.pi
        events: list[str] = []
        if self.alt <= 0.0:
            self.alt = 0.0
            self.vz = max(self.vz, 0.0)
            if self.control == Control.LAND and self.landed_state != LandedState.ON_GROUND:
                self.landed_state = LandedState.ON_GROUND
                self.vx = self.vy = self.vz = 0.0
                events.append("touchdown")
        elif self.landed_state == LandedState.ON_GROUND and self.alt > 0.05:
            self.landed_state = LandedState.IN_AIR
        if (self.landed_state == LandedState.TAKEOFF
                and self.alt >= self.target_alt - TAKEOFF_DONE_TOL_M):
            self.landed_state = LandedState.IN_AIR
            events.append("takeoff_done")
        return events


    def _settled(self) -> bool:
        """Holding exactly on a position target, at rest, heading reached: nothing to integrate."""
        return (self.control == _POSITION and self.vx == 0.0 and self.vy == 0.0 and self.vz == 0.0
                and self.x == self.target_xy[0] and self.y == self.target_xy[1] and self.alt == self.target_alt
                and (self.target_yaw is None or self.yaw_rad == self.target_yaw)
                and self.landed_state != LandedState.TAKEOFF)


def _wrap(yaw_rad: float | None) -> float | None:
    """Angle wrapped to [-pi, pi), or None."""
    if yaw_rad is None:
        return None
    return (yaw_rad + math.pi) % (2 * math.pi) - math.pi


def _approach2(vx: float, vy: float, tx: float, ty: float, max_dv: float) -> tuple[float, float]:
    """Move ``(vx, vy)`` toward ``(tx, ty)`` by at most ``max_dv`` (Euclidean)."""
    dx, dy = tx - vx, ty - vy
    d = math.hypot(dx, dy)
    if d <= max_dv:
        return tx, ty
    return vx + dx / d * max_dv, vy + dy / d * max_dv
