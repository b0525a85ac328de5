"""Real autopilots as the world sees them: each one read from its own ground-station link.

:class:`TelemetryVehicle` is a ``mav_sat.sitl.vehicle_source.VehicleSource`` built from what one autopilot
reports: GLOBAL_POSITION_INT (lat/lon through ``mav_sat.sitl.geodesy`` from the team's area origin
into the area frame; ``relative_alt`` as the altitude above home), ATTITUDE (heading),
HEARTBEAT (armed, mode: PX4 OFFBOARD = main mode 6, ArduPilot GUIDED = 4), EXTENDED_SYS_STATE
(landed state) and SYSTEM_TIME (the autopilot's UNIX time, to map the team start onto its clock
as its companion does). Its clock (:meth:`TelemetryVehicle.time_s`) is the autopilot's
``time_boot_ms`` of the latest report, advanced by the wall time since it came times the speed
factor.

Links (a second link beside the companion's, as a ground station's):

* :class:`UdpTelemetry`: PX4 instance ``i`` sends its ground-station stream from UDP
  ``18570 + i`` to UDP 14550, every instance to the same port: one socket bound on 14550 reads
  them all (told apart by system id) and sends each its requests at ``18570 + i``;
* :class:`TcpTelemetry`: ArduCopter instance ``i``'s SERIAL1, a TCP server on ``5762 + 10 i``
  (opened only once SERIAL0 has its client: connecting is retried, never blocking).

Streams are asked for with MAV_CMD_SET_MESSAGE_INTERVAL only (never REQUEST_DATA_STREAM, which
resets whole groups on ArduPilot), again every 2 s until positions come, then every 10 s.

Imports: pymavlink, ``mav_sat.sitl.link``, ``mav_sat.sitl.geodesy``, ``mav_sat.sitl.config``.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from collections import deque
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mav_sat.sitl.config import AUTOPILOT_COMPID, TEAM_GCS_COMPID, TEAM_GCS_SYSID, FaultSpec
from mav_sat.sitl.geodesy import AreaGeodesy
from mav_sat.sitl.link import Addr, Link, Sender

log = logging.getLogger(__name__)

MAV_CMD_SET_MESSAGE_INTERVAL = 511
#: (message id, rate Hz) asked for on every autopilot's ground-station link.
STREAMS_HZ = ((33, 20.0), (30, 10.0), (0, 1.0), (245, 2.0), (2, 1.0))  # GLOBAL_POSITION_INT, ATTITUDE,
# HEARTBEAT, EXTENDED_SYS_STATE, SYSTEM_TIME
#: Streams PX4's start script sets to 10-50 Hz on the ground-station link that the world does not
#: read: switched off (interval -1) to spare the CPU (POSITION_TARGET_LOCAL_NED, LOCAL_POSITION_NED,
#: ATTITUDE_QUATERNION, ATTITUDE_TARGET, SERVO_OUTPUT_RAW, RC_CHANNELS, OPTICAL_FLOW_RAD).
STREAMS_OFF = (85, 32, 31, 83, 36, 65, 106)
MAV_AUTOPILOT_ARDUPILOTMEGA, MAV_AUTOPILOT_PX4 = 3, 12
PX4_MAIN_OFFBOARD, APM_GUIDED = 6, 4
ARMED_FLAG = 128
#: MAV_LANDED_STATE values that mean "in the air".
AIRBORNE_STATES = (2, 3, 4)
#: Without EXTENDED_SYS_STATE, airborne means higher than this above home (m).
AIRBORNE_ALT_M = 0.5
UNIX_USEC_MIN = 10 ** 15


class TelemetryVehicle:
    """One real vehicle, from its autopilot's reports (see module docstring).

    Args:
        index: vehicle index (agent ``index``).
        sysid: the autopilot's system id (only its component 1 is read).
        home_xy: where its home is in the area frame (m), for the truth header.
        geo: the team's area geodesy (area origin).
        speed_factor: the autopilot's simulation speed-up (1 for a real vehicle).
    """

    def __init__(self, index: int, sysid: int, home_xy: tuple[float, float], geo: AreaGeodesy,
                 speed_factor: float = 1.0) -> None:
        self.index = index
        self.sysid = sysid
        self.home_xy = (float(home_xy[0]), float(home_xy[1]))
        self.geo = geo
        self.speed_factor = speed_factor
        self._x = self._y = self._alt = math.nan
        self._yaw = 0.0
        self._armed = False
        self._mode = -1
        self._autopilot = 0
        self._landed: int | None = None
        self._boot_s: float | None = None
        self._boot_wall_s: float = 0.0
        self.unix_minus_boot_s: float | None = None
        self.positions = 0
        self.position_wall_s: float | None = None
        #: Recent reports ``(time_boot_s, x, y, alt)`` (about 10 s at 20 Hz).
        self.history: deque[tuple[float, float, float, float]] = deque(maxlen=256)
        #: STATUSTEXT the autopilot sent (logged as they come).
        self.texts: list[str] = []

    # -- the VehicleSource interface ---------------------------------------------------
    @property
    def x(self) -> float:
        return self._x

    @property
    def y(self) -> float:
        return self._y

    @property
    def alt(self) -> float:
        return self._alt

    @property
    def yaw_rad(self) -> float:
        return self._yaw

    @property
    def armed(self) -> bool:
        return self._armed

    @property
    def custom_mode(self) -> int:
        """HEARTBEAT.custom_mode of the last report (-1 before one)."""
        return self._mode

    @property
    def known(self) -> bool:
        return self.positions > 0

    @property
    def airborne(self) -> bool:
        if self._landed is not None and self._landed != 0:
            return self._landed in AIRBORNE_STATES
        return self.known and self._alt > AIRBORNE_ALT_M

    @property
    def offboard(self) -> bool:
        if self._autopilot == MAV_AUTOPILOT_PX4:
            return (self._mode >> 16) & 0xFF == PX4_MAIN_OFFBOARD
        if self._autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
            return self._mode == APM_GUIDED
        return False

    def time_s(self) -> float:
        """The autopilot's clock now (s since its boot), ``-inf`` before its first timed report."""
        if self._boot_s is None:
            return -math.inf
        return self._boot_s + (time.monotonic() - self._boot_wall_s) * self.speed_factor

    def sample_at(self, t_s: float) -> tuple[float, float, float] | None:
        """The reported ``(x, y, alt)`` at autopilot time ``t_s``, interpolated between the two
        reports around it; None until a report at or after ``t_s`` has come."""
        h = self.history
        if not h or h[-1][0] < t_s:
            return None
        after = h[-1]
        for rec in reversed(h):
            if rec[0] < t_s:
                f = (t_s - rec[0]) / (after[0] - rec[0]) if after[0] > rec[0] else 1.0
                return tuple(rec[j] + f * (after[j] - rec[j]) for j in (1, 2, 3))  # type: ignore[return-value]
            after = rec
        return after[1], after[2], after[3]

    def boot_of_unix(self, unix_s: float) -> float | None:
        """A UNIX time on this autopilot's clock (through its SYSTEM_TIME), or None."""
        return None if self.unix_minus_boot_s is None else unix_s - self.unix_minus_boot_s

    # -- updates -----------------------------------------------------------------------
    def _advance(self, boot_ms: int) -> None:
        t = boot_ms / 1000.0
        if self._boot_s is None or t >= self._boot_s:
            self._boot_s, self._boot_wall_s = t, time.monotonic()

    def take(self, msg: Any) -> bool:
        """Take one message of this autopilot; True when it was a new position."""
        if msg.get_srcComponent() != AUTOPILOT_COMPID:
            return False
        t = msg.get_type()
        if t == "GLOBAL_POSITION_INT":
            if msg.lat == 0 and msg.lon == 0:  # ArduPilot's "no position yet"
                return False
            x, y, _ = self.geo.to_area(msg.lat / 1e7, msg.lon / 1e7, 0.0)
            alt = msg.relative_alt / 1000.0
            if not all(math.isfinite(v) for v in (x, y, alt)):
                return False
            self._x, self._y, self._alt = x, y, alt
            self._advance(int(msg.time_boot_ms))
            self.history.append((msg.time_boot_ms / 1000.0, x, y, alt))
            self.positions += 1
            self.position_wall_s = time.monotonic()
            return True
        if t == "HEARTBEAT":
            if msg.type in (6, 18, 26, 27):  # GCS, onboard controller, gimbal, ADSB: not a vehicle
                return False
            self._armed = bool(msg.base_mode & ARMED_FLAG)
            self._mode = int(msg.custom_mode)
            self._autopilot = int(msg.autopilot)
        elif t == "ATTITUDE":
            if math.isfinite(msg.yaw):
                self._yaw = float(msg.yaw) % (2.0 * math.pi)
            self._advance(int(msg.time_boot_ms))
        elif t == "EXTENDED_SYS_STATE":
            self._landed = int(msg.landed_state)
        elif t == "STATUSTEXT":  # what the autopilot tells its pilot (failsafes, arming checks)
            text = msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) else str(msg.text)
            self.texts.append(text.rstrip("\x00"))
            log.warning("vehicle %d says: %s", self.sysid, self.texts[-1])
        elif t == "SYSTEM_TIME":
            if msg.time_unix_usec >= UNIX_USEC_MIN:  # 0 until the autopilot has GPS time
                self._advance(int(msg.time_boot_ms))
                self.unix_minus_boot_s = msg.time_unix_usec / 1e6 - msg.time_boot_ms / 1000.0
        return False


class _Requests:
    """Asks one autopilot for the streams (SET_MESSAGE_INTERVAL), again until positions come."""

    def __init__(self, vehicle: TelemetryVehicle) -> None:
        self.vehicle = vehicle
        self.next_wall_s = 0.0
        self.sent = 0

    def due(self) -> bool:
        return time.monotonic() >= self.next_wall_s

    def send(self, mav: Any) -> None:
        for mid, hz in STREAMS_HZ:
            mav.command_long_send(self.vehicle.sysid, AUTOPILOT_COMPID, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  float(mid), 1e6 / hz, 0, 0, 0, 0, 0)
        for mid in STREAMS_OFF:
            mav.command_long_send(self.vehicle.sysid, AUTOPILOT_COMPID, MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                  float(mid), -1.0, 0, 0, 0, 0, 0)
        self.sent += 1
        self.next_wall_s = time.monotonic() + (10.0 if self.vehicle.known else 2.0)


class UdpTelemetry:
    """PX4: one UDP socket on ``host:gcs_port`` reading every instance's ground-station stream.

    Args:
        host: loopback address.
        gcs_port: the port every PX4 sends its ground-station stream to (14550).
        vehicles: the vehicles, each with its instance's request address ``(host, 18570 + i)``.
        addrs: per vehicle, the address its autopilot listens on for the ground station.
    """

    def __init__(self, host: str, gcs_port: int, vehicles: list[TelemetryVehicle], addrs: list[Addr]) -> None:
        self.link = Link("telemetry", host, gcs_port, [], FaultSpec(), np.random.default_rng(0), None)
        self.vehicles = vehicles
        self.by_sysid = {v.sysid: v for v in vehicles}
        self.requests = [_Requests(v) for v in vehicles]
        self.senders = [Sender(TEAM_GCS_SYSID, TEAM_GCS_COMPID, [(self.link, None, a)], lambda: 0.0, None)
                        for a in addrs]
        self.other_sysids: set[int] = set()

    def fds(self) -> list[Any]:
        return [self.link.sock]

    def maintain(self) -> None:
        for req, snd in zip(self.requests, self.senders, strict=True):
            if req.due():
                req.send(snd.mav)

    def receive(self) -> list[TelemetryVehicle]:
        """Read everything pending; the vehicles that reported a new position, in order."""
        moved = []
        for m, _ in self.link.receive(0.0):
            v = self.by_sysid.get(m.get_srcSystem())
            if v is None:
                self.other_sysids.add(m.get_srcSystem())
                continue
            if v.take(m):
                moved.append(v)
        return moved

    def counts(self) -> dict[str, Any]:
        return {"link": dict(self.link.counts), "requests": [r.sent for r in self.requests]}

    def close(self) -> None:
        self.link.close()


class _TcpConn:
    """One ArduCopter TCP link, connected lazily (never blocking the world's loop)."""

    def __init__(self, addr: Addr, vehicle: TelemetryVehicle) -> None:
        self.addr = addr
        self.vehicle = vehicle
        self.sock: socket.socket | None = None
        self.next_try_wall_s = 0.0
        self.parser = mavlink2.MAVLink(None, 0, 0)
        self.parser.robust_parsing = True
        self.mav = mavlink2.MAVLink(self, TEAM_GCS_SYSID, TEAM_GCS_COMPID)
        self.requests = _Requests(vehicle)
        self.connects = 0
        self.bad = 0

    def write(self, buf: bytes) -> None:
        if self.sock is None:
            return
        try:
            self.sock.sendall(buf)
        except OSError:
            self._drop()

    def _drop(self) -> None:
        if self.sock is not None:
            self.sock.close()
        self.sock = None
        self.next_try_wall_s = time.monotonic() + 0.5

    def maintain(self) -> None:
        if self.sock is None and time.monotonic() >= self.next_try_wall_s:
            try:
                s = socket.create_connection(self.addr, timeout=0.2)
            except OSError:
                self.next_try_wall_s = time.monotonic() + 0.5
                return
            s.setblocking(False)
            self.sock = s
            self.connects += 1
            self.parser = mavlink2.MAVLink(None, 0, 0)
            self.parser.robust_parsing = True
            self.requests.next_wall_s = 0.0
        if self.sock is not None and self.requests.due():
            self.requests.send(self.mav)

    def receive(self) -> list[Any]:
        if self.sock is None:
            return []
        out: list[Any] = []
        for _ in range(64):
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self._drop()
                break
            if not data:
                self._drop()
                break
            try:
                msgs = self.parser.parse_buffer(data) or []
            except Exception:  # noqa: BLE001 - untrusted bytes never stop the world
                self.bad += 1
                continue
            for m in msgs:
                if m.get_type() == "BAD_DATA":
                    self.bad += 1
                elif m.get_srcSystem() == self.vehicle.sysid:
                    out.append(m)
        return out


class TcpTelemetry:
    """ArduCopter: one TCP client per vehicle (``addrs[i]``: instance ``i``'s SERIAL1)."""

    def __init__(self, vehicles: list[TelemetryVehicle], addrs: list[Addr]) -> None:
        self.vehicles = vehicles
        self.conns = [_TcpConn(a, v) for a, v in zip(addrs, vehicles, strict=True)]

    def fds(self) -> list[Any]:
        return [c.sock for c in self.conns if c.sock is not None]

    def maintain(self) -> None:
        for c in self.conns:
            c.maintain()

    def receive(self) -> list[TelemetryVehicle]:
        moved = []
        for c in self.conns:
            for m in c.receive():
                if c.vehicle.take(m):
                    moved.append(c.vehicle)
        return moved

    def counts(self) -> dict[str, Any]:
        return {"connects": [c.connects for c in self.conns], "bad": [c.bad for c in self.conns],
                "requests": [c.requests.sent for c in self.conns]}

    def close(self) -> None:
        for c in self.conns:
            c._drop()
