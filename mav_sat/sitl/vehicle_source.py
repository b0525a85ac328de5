"""The one interface between the world and the vehicles it flies around.

The world (``mav_sat.sitl.world``: rogue drones, ranging, truth, episode starts) sees every vehicle
only through a :class:`VehicleSource`: where it is in the area frame (``x`` east, ``y`` north,
``alt`` above home, m), its heading, whether it is armed, airborne and in the mode a companion
commands (PX4 OFFBOARD / ArduPilot GUIDED), and the vehicle's own clock. Two implementations:

* :class:`FakeVehicle`: one of the fake autopilot's in-process vehicles (``mav_sat.sitl.autopilot``);
  its position is the simulation's truth and its clock the sitl's simulated clock;
* ``mav_sat.sitl.realworld.telemetry.TelemetryVehicle``: a real autopilot (PX4 SIH, ArduCopter SITL, a vehicle
  in the field), read from its own ground-station link; its position is what the autopilot
  reports (GLOBAL_POSITION_INT) and its clock the autopilot's ``time_boot_ms``.

Imports: the standard library and ``mav_sat.sitl.autopilot`` (for the fake's adapter) only.
"""

from __future__ import annotations

from typing import Protocol

from mav_sat.sitl.autopilot import Autopilot


class VehicleSource(Protocol):
    """What the world reads of one vehicle (attributes are the latest known values)."""

    index: int
    sysid: int
    home_xy: tuple[float, float]

    @property
    def x(self) -> float: ...  # area frame, east (m)

    @property
    def y(self) -> float: ...  # area frame, north (m)

    @property
    def alt(self) -> float: ...  # above home (m)

    @property
    def yaw_rad(self) -> float: ...  # heading, clockwise from north (rad)

    @property
    def armed(self) -> bool: ...

    @property
    def airborne(self) -> bool: ...

    @property
    def offboard(self) -> bool: ...  # in the mode a companion commands (OFFBOARD / GUIDED)

    @property
    def known(self) -> bool: ...  # a position has been reported at all

    def time_s(self) -> float: ...  # the vehicle's own clock now (s since its boot)


class FakeVehicle:
    """A :class:`VehicleSource` over one of the fake autopilot's vehicles (the simulation's truth)."""

    def __init__(self, ap: Autopilot) -> None:
        self.ap = ap
        self.v = ap.v
        self.index = ap.index
        self.sysid = ap.sysid
        self.home_xy = ap.v.home_xy

    @property
    def x(self) -> float:
        return self.v.x

    @property
    def y(self) -> float:
        return self.v.y

    @property
    def alt(self) -> float:
        return self.v.alt

    @property
    def yaw_rad(self) -> float:
        return self.v.yaw_rad

    @property
    def armed(self) -> bool:
        return self.v.armed

    @property
    def airborne(self) -> bool:
        return not self.v.on_ground

    @property
    def offboard(self) -> bool:
        return bool(self.ap.persona.offboard_active())

    @property
    def known(self) -> bool:
        return True

    def time_s(self) -> float:
        return float(self.ap.clock.now_s)
