"""The abstract vehicle link the controller flies through, and what it reports.

A :class:`VehicleLink` is one companion computer's connection to its autopilot: connect,
wait for a healthy vehicle, ask for the telemetry the controller needs at the rates it needs,
arm, take off, start offboard (PX4 OFFBOARD / ArduPilot GUIDED), send local NED position
setpoints, hold, return, land. Incoming traffic updates a :class:`VehicleState` and yields
events (:class:`Scan` from the ranging sensor, :class:`Announcement` from the sitl's world).

Every message is validated where it enters (:func:`check_message`): wrong source system,
non-finite or absurd fields are dropped and counted in ``VehicleState.dropped`` by reason,
never acted on.

Times: ``VehicleState.time_s`` is the *autopilot's* clock (``time_boot_ms`` /
``time_usec`` of its messages, s); ``*_wall_s`` fields are ``time.monotonic()`` of this
process. Positions are in the vehicle's local NED (``north_m, east_m, down_m``, origin at its
home) or geodetic (``lat_deg, lon_deg, amsl_m``).

Imports: numpy and ``mav_sat.onboard.ranging`` only (no MAVLink library: the backends bring theirs).
"""

from __future__ import annotations

import abc
import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mav_sat.onboard.ranging import RANGING_COMPONENT_ID, decode_obstacle_distance

__all__ = [
    "LinkError",
    "Scan",
    "Announcement",
    "VehicleState",
    "VehicleLink",
    "check_message",
    "PX4",
    "ARDUPILOT",
    "MAV_AUTOPILOT_PX4",
    "MAV_AUTOPILOT_ARDUPILOTMEGA",
    "TELEMETRY_RATES_HZ",
    "WORLD_COMPONENT_ID",
]

PX4, ARDUPILOT = "px4", "ardupilot"
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
#: Component of the sitl's world (EP_START / EP_END): MAV_COMP_ID_ONBOARD_COMPUTER.
WORLD_COMPONENT_ID = 191
AUTOPILOT_COMPONENT_ID = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128

#: Telemetry the controller asks for (message name -> Hz, in the autopilot's time).
TELEMETRY_RATES_HZ: dict[str, float] = {
    "LOCAL_POSITION_NED": 10.0,
    "GLOBAL_POSITION_INT": 5.0,
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 2.0,
    "HOME_POSITION": 0.5,
    # not used: switched off (rate 0) to save the companion's CPU and the radio's bandwidth
    "ATTITUDE": 0.0,
    "GPS_RAW_INT": 0.0,
}

#: PX4 custom modes (main << 16 | sub << 24) and ArduCopter mode numbers used here.
PX4_OFFBOARD = 6 << 16
PX4_HOLD = (4 << 16) | (3 << 24)
PX4_RTL = (4 << 16) | (5 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
APM_GUIDED, APM_RTL, APM_LAND, APM_BRAKE = 4, 6, 9, 17

#: Largest plausible local position (m) and speed (m/s): beyond is garbage.
MAX_ABS_POS_M = 1.0e5
MAX_ABS_VEL_M_S = 200.0


class LinkError(RuntimeError):
    """The link cannot do what was asked (no vehicle, command denied, timeout); the message
    says what was expected, what came, and what to check."""


@dataclass(frozen=True)
class Scan:
    """One decoded ranging scan (OBSTACLE_DISTANCE from component 158).

    Attributes:
        time_s: autopilot time of the scan (s).
        returns: ``(K, 2)`` ``(range_m, bearing_rad)``, bearing clockwise from north.
    """

    time_s: float
    returns: np.ndarray


@dataclass(frozen=True)
class Announcement:
    """A NAMED_VALUE_INT from the world (``EP_START`` / ``EP_END``) or a peer.

    Attributes:
        name: the name (``"EP_START"``, ``"EP_END"``, ...).
        value: the integer value (episode number; ``EP_END -1``: all done).
        time_s: its ``time_boot_ms`` in s (EP_START: the episode's start time).
        sysid, compid: source.
    """

    name: str
    value: int
    time_s: float
    sysid: int = 0
    compid: int = 0


@dataclass
class VehicleState:
    """What the link knows about its vehicle. Updated by :meth:`VehicleLink.poll`.

    Attributes:
        sysid: the autopilot's MAVLink system id (only its messages are accepted).
        time_s: latest autopilot time seen (s), or None.
        heartbeat_wall_s: monotonic time of the last HEARTBEAT, or None.
        heartbeat_time_s: autopilot time at the last HEARTBEAT, or None.
        autopilot: HEARTBEAT.autopilot (3 ArduPilot, 12 PX4), or None.
        armed, base_mode, custom_mode: from the last HEARTBEAT.
        ned: ``(north_m, east_m, down_m)`` from LOCAL_POSITION_NED, or None.
        ned_time_s: autopilot time of ``ned``.
        vel_ned: ``(vn, ve, vd)`` m/s.
        geodetic: ``(lat_deg, lon_deg, amsl_m, rel_alt_m)`` from GLOBAL_POSITION_INT, or None.
        home: ``(lat_deg, lon_deg, amsl_m)`` from HOME_POSITION, or None.
        landed_state: EXTENDED_SYS_STATE.landed_state (0 unknown, 1 ground, 2 air, 3, 4).
        received: messages accepted, by type.
        dropped: messages dropped, by reason.
        ack: last COMMAND_ACK result by command id.
    """

    sysid: int
    time_s: float | None = None
    heartbeat_wall_s: float | None = None
    heartbeat_time_s: float | None = None
    autopilot: int | None = None
    armed: bool = False
    base_mode: int = 0
    custom_mode: int = 0
    ned: tuple[float, float, float] | None = None
    ned_time_s: float | None = None
    vel_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    geodetic: tuple[float, float, float, float] | None = None
    home: tuple[float, float, float] | None = None
    landed_state: int = 0
    received: Counter[str] = field(default_factory=Counter)
    dropped: Counter[str] = field(default_factory=Counter)
    ack: dict[int, int] = field(default_factory=dict)

    @property
    def flavour(self) -> str | None:
        if self.autopilot == MAV_AUTOPILOT_PX4:
            return PX4
        if self.autopilot == MAV_AUTOPILOT_ARDUPILOTMEGA:
            return ARDUPILOT
        return None

    def offboard_active(self) -> bool:
        """PX4 in OFFBOARD, or ArduPilot in GUIDED."""
        if self.flavour == ARDUPILOT:
            return self.custom_mode == APM_GUIDED
        return self.custom_mode == PX4_OFFBOARD

    def in_air(self) -> bool:
        if self.landed_state in (2, 3, 4):
            return True
        return self.ned is not None and -self.ned[2] > 0.5

    def advance_time(self, t_s: float) -> None:
        """Move the autopilot clock forward (a jump back of > 5 s is a reboot: accepted)."""
        if self.time_s is None or t_s >= self.time_s or t_s < self.time_s - 5.0:
            self.time_s = t_s


def _finite(*vals: Any) -> bool:
    try:
        return all(math.isfinite(float(v)) for v in vals)
    except (TypeError, ValueError, OverflowError):
        return False


def check_message(msg: Any, state: VehicleState) -> str:
    """Why ``msg`` (anything with pymavlink-like attributes) must be dropped, or "" to accept.

    Only messages from the vehicle's own system are accepted; the ranging sensor's
    OBSTACLE_DISTANCE only from component 158, announcements only from the world's component.
    Time stamps, positions and velocities must be finite and plausible.
    """
    mtype = msg.get_type()
    if mtype == "BAD_DATA":
        return "bad_data"
    if msg.get_srcSystem() != state.sysid:
        return "wrong_sysid"
    comp = msg.get_srcComponent()
    if mtype == "OBSTACLE_DISTANCE":
        if comp != RANGING_COMPONENT_ID:
            return "wrong_compid"
        return "" if _finite(msg.time_usec) and 0 <= msg.time_usec < 2 ** 63 else "bad_time"
    if mtype == "NAMED_VALUE_INT":
        if comp != WORLD_COMPONENT_ID:
            return "wrong_compid"
        return "" if _finite(msg.time_boot_ms, msg.value) else "non_finite"
    if comp != AUTOPILOT_COMPONENT_ID:
        return "wrong_compid"
    if mtype == "LOCAL_POSITION_NED":
        vals = (msg.x, msg.y, msg.z, msg.vx, msg.vy, msg.vz)
        if not _finite(*vals):
            return "non_finite"
        if max(abs(msg.x), abs(msg.y), abs(msg.z)) > MAX_ABS_POS_M or max(
                abs(msg.vx), abs(msg.vy), abs(msg.vz)) > MAX_ABS_VEL_M_S:
            return "absurd"
    elif mtype == "GLOBAL_POSITION_INT":
        if not (-90e7 <= msg.lat <= 90e7 and -180e7 <= msg.lon <= 180e7):
            return "absurd"
    elif mtype == "HOME_POSITION":
        if not (-90e7 <= msg.latitude <= 90e7 and -180e7 <= msg.longitude <= 180e7):
            return "absurd"
    return ""


class VehicleLink(abc.ABC):
    """One companion computer's link to its autopilot (see module docstring).

    Args:
        url: connection string of the backend (pymavlink: ``udpin:127.0.0.1:14540``,
            ``tcp:host:port``, ``/dev/ttyAMA0,921600`` ...).
        sysid: the autopilot's system id (vehicle ``i`` is ``i + 1``).
        flavour: expected autopilot, ``"px4"`` or ``"ardupilot"``; None accepts either.
        signing_key: 32-byte MAVLink 2 signing key: sign all sent, accept only signed.
    """

    def __init__(self, url: str, sysid: int, flavour: str | None = None,
                 signing_key: bytes | None = None) -> None:
        if not isinstance(sysid, int) or not 1 <= sysid <= 255:
            raise ValueError(f"autopilot sysid must be an integer in 1..255, got {sysid!r}")
        if flavour not in (None, PX4, ARDUPILOT):
            raise ValueError(f"flavour must be 'px4' or 'ardupilot', got {flavour!r}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"a MAVLink 2 signing key has 32 bytes, got {len(signing_key)}")
        self.url = url
        self.flavour = flavour
        self.signing_key = signing_key
        self.state = VehicleState(sysid=sysid)
        self.sent: Counter[str] = Counter()

    # -- lifecycle -------------------------------------------------------------------------
    @abc.abstractmethod
    def connect(self, timeout_s: float) -> None:
        """Open the link and wait for the autopilot's HEARTBEAT (raises LinkError)."""

    @abc.abstractmethod
    def close(self) -> None:
        """Release the link (idempotent)."""

    @abc.abstractmethod
    def poll(self, timeout_s: float) -> list[Scan | Announcement]:
        """Process what arrived (waiting at most ``timeout_s`` for the first message);
        return the ranging scans and announcements among it, in arrival order."""

    # -- telemetry -------------------------------------------------------------------------
    @abc.abstractmethod
    def request_telemetry(self, rates_hz: dict[str, float] = TELEMETRY_RATES_HZ) -> None:
        """Ask the autopilot for each message at its rate (SET_MESSAGE_INTERVAL; ArduPilot
        also REQUEST_DATA_STREAM), and for HOME_POSITION once."""

    def wait_healthy(self, timeout_s: float, wall_clock: Any = time.monotonic) -> None:
        """Wait until heartbeat, local position and home (or a global position) arrive,
        re-requesting telemetry every 2 s; raise LinkError naming what never came."""
        deadline = wall_clock() + timeout_s
        next_request = 0.0
        while True:
            now = wall_clock()
            missing = self.missing_telemetry()
            if not missing:
                return
            if now >= deadline:
                raise LinkError(f"vehicle {self.state.sysid} on {self.url} not healthy within "
                                f"{timeout_s} s: no {', '.join(missing)}; does the autopilot stream "
                                "telemetry (ArduPilot: stream rates / SET_MESSAGE_INTERVAL)?")
            if now >= next_request:
                self.request_telemetry()
                next_request = now + 2.0
            self.poll(0.05)

    def missing_telemetry(self) -> list[str]:
        s = self.state
        missing = []
        if s.heartbeat_wall_s is None:
            missing.append("HEARTBEAT")
        if s.ned is None:
            missing.append("LOCAL_POSITION_NED")
        if s.home is None and s.geodetic is None:
            missing.append("HOME_POSITION or GLOBAL_POSITION_INT")
        return missing

    # -- commands --------------------------------------------------------------------------
    @abc.abstractmethod
    def arm(self, timeout_s: float = 5.0) -> None:
        """Arm (raises LinkError when refused or not acknowledged)."""

    @abc.abstractmethod
    def takeoff(self, altitude_m: float, timeout_s: float = 5.0) -> None:
        """Take off to ``altitude_m`` above home (returns once accepted, not once there)."""

    @abc.abstractmethod
    def start_offboard(self, north_m: float, east_m: float, down_m: float, timeout_s: float = 5.0) -> None:
        """Stream a first setpoint, then switch to PX4 OFFBOARD / ArduPilot GUIDED."""

    @abc.abstractmethod
    def send_position_ned(self, north_m: float, east_m: float, down_m: float) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED (position only, MAV_FRAME_LOCAL_NED)."""

    @abc.abstractmethod
    def hold(self) -> None:
        """Ask for PX4 HOLD / ArduPilot BRAKE (fire and forget)."""

    @abc.abstractmethod
    def return_to_launch(self) -> None:
        """Ask for RTL (fire and forget; the caller repeats until the mode shows it)."""

    @abc.abstractmethod
    def land(self) -> None:
        """Ask to land here (fire and forget; the caller repeats until the mode shows it)."""

    # -- swarm-facing helpers --------------------------------------------------------------
    def heartbeat_age(self, wall_now_s: float) -> tuple[float, float]:
        """``(autopilot-time age, wall-clock age)`` of the last HEARTBEAT (inf if none)."""
        s = self.state
        if s.heartbeat_wall_s is None:
            return math.inf, math.inf
        ap_age = (s.time_s - s.heartbeat_time_s) if (s.time_s is not None and s.heartbeat_time_s
                                                     is not None) else 0.0
        return ap_age, wall_now_s - s.heartbeat_wall_s

    # -- shared decoding (both backends feed pymavlink-like objects through here) ----------
    def _accept(self, msg: Any) -> Scan | Announcement | None:
        """Validate and apply one message to the state; return an event or None."""
        s = self.state
        why = check_message(msg, s)
        if why:
            s.dropped[why] += 1
            return None
        mtype = msg.get_type()
        s.received[mtype] += 1
        if mtype == "HEARTBEAT":
            if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID or msg.type in (6, 18):  # GCS, tracker
                return None
            s.heartbeat_wall_s = time.monotonic()
            s.heartbeat_time_s = s.time_s
            s.autopilot = int(msg.autopilot)
            s.base_mode = int(msg.base_mode)
            s.custom_mode = int(msg.custom_mode)
            s.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        elif mtype == "LOCAL_POSITION_NED":
            t = msg.time_boot_ms / 1000.0
            s.advance_time(t)
            s.ned = (float(msg.x), float(msg.y), float(msg.z))
            s.vel_ned = (float(msg.vx), float(msg.vy), float(msg.vz))
            s.ned_time_s = t
        elif mtype == "GLOBAL_POSITION_INT":
            s.advance_time(msg.time_boot_ms / 1000.0)
            s.geodetic = (msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0, msg.relative_alt / 1000.0)
        elif mtype == "HOME_POSITION":
            s.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif mtype == "EXTENDED_SYS_STATE":
            s.landed_state = int(msg.landed_state)
        elif mtype == "COMMAND_ACK":
            s.ack[int(msg.command)] = int(msg.result)
        elif mtype == "OBSTACLE_DISTANCE":
            t = msg.time_usec / 1e6
            s.advance_time(t)
            scan = decode_obstacle_distance(msg)
            if not scan.ok:
                s.dropped["bad_scan"] += 1
                return None
            return Scan(t, np.array(scan.returns, dtype=np.float64))
        elif mtype == "NAMED_VALUE_INT":
            name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
            return Announcement(name.rstrip("\x00"), int(msg.value), msg.time_boot_ms / 1000.0,
                                msg.get_srcSystem(), msg.get_srcComponent())
        return None
