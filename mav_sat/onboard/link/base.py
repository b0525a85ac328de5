"""The abstract vehicle link the controller flies through, and what it reports.

A :class:`VehicleLink` is one companion computer's connection to its autopilot: connect,
wait for a healthy vehicle, ask for the telemetry the controller needs at the rates it needs,
arm, take off, start offboard (PX4 OFFBOARD / ArduPilot GUIDED), send geodetic position
setpoints (SET_POSITION_TARGET_GLOBAL_INT, altitude relative to home), hold, return, land,
and send the companion's own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER, 1 Hz wall clock).
Incoming traffic updates a :class:`VehicleState` and yields events (:class:`Scan` from the
ranging sensor, :class:`Announcement` from the sitl's world).

Every message is validated where it enters (:func:`check_message`): wrong source system,
non-finite or absurd fields are dropped and counted in ``VehicleState.dropped`` by reason,
never acted on.

Times: ``VehicleState.time_s`` is the *autopilot's* clock (``time_boot_ms`` of its own
messages, s); only the autopilot's messages move it, never a sensor's OBSTACLE_DISTANCE,
whose ``time_usec`` may be UNIX time (ArduPilot treats it so): a scan's time is mapped onto
the autopilot clock through SYSTEM_TIME (:meth:`VehicleState.unix_to_boot_s`). ``*_wall_s``
fields are ``time.monotonic()`` of this process.

Positions: real autopilots report LOCAL_POSITION_NED relative to their *EKF origin*
(GPS_GLOBAL_ORIGIN), not home (ArduPilot's HOME_POSITION has x = y = z = 0 always; PX4 gives
home's offset from the origin in HOME_POSITION.x/y/z). The controller therefore works in
geodetic coordinates: its own position is GLOBAL_POSITION_INT (``lat_deg, lon_deg, amsl_m,
rel_alt_m``, altitude above home) and its setpoints are SET_POSITION_TARGET_GLOBAL_INT in
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6). ``ned`` (LOCAL_POSITION_NED), ``ekf_origin`` and
``home_local_ned`` are kept for health checks and diagnostics only.

System id: ``sysid`` 0 means "learn it": the first autopilot HEARTBEAT (component 1, not a
ground station or companion) on the link fixes it (MAV_SYS_ID / SYSID_THISMAV default to 1
on real firmware; see docs/deploy.md).

The state and the event types (:class:`VehicleState`, :class:`Scan`, :class:`Announcement`)
live in :mod:`mav_sat.onboard.link.state`; this module re-exports them.

Requests (connect, arm, take-off, modes, offboard, RTL, LAND, parameters) never wait: each
``request_*`` returns a :class:`~mav_sat.onboard.link.requests.Pending` that the link advances
at every :meth:`VehicleLink.poll` (COMMAND_ACK matched by command id, repeated with the
confirmation field one higher, bounded: :mod:`mav_sat.onboard.link.requests`) and the caller
looks at on a later tick. The blocking methods of the same names (``connect``, ``arm``, ...)
are :meth:`VehicleLink.wait` over them, for tools and tests.

Scans on a separate ranging link get the autopilot link's clock mapping, pose and yaw
(:meth:`VehicleLink.map_scans_with`, :mod:`mav_sat.onboard.link.scan_clock`).

Imports: numpy, ``mav_sat.onboard.link.*`` and ``mav_sat.onboard.ranging`` only (no MAVLink
library: the backends bring theirs).
"""

from __future__ import annotations

import abc
import math
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

import numpy as np

from mav_sat.onboard.link.errors import CommandRefused, LinkError, LinkStopped, NoHeartbeat
from mav_sat.onboard.link.modes import (
    APM_BRAKE,
    APM_GUIDED,
    APM_LAND,
    APM_LOITER,
    APM_RTL,
    APM_STABILIZE,
    ARDUPILOT,
    PX4,
    PX4_HOLD,
    PX4_LAND,
    PX4_OFFBOARD,
    PX4_POSCTL,
    PX4_RTL,
    mode_name,
)
from mav_sat.onboard.link.requests import Pending, RequestQueue, answered, failed
from mav_sat.onboard.link.scan_clock import ScanClock
from mav_sat.onboard.link.state import (
    MAV_AUTOPILOT_ARDUPILOTMEGA,
    MAV_AUTOPILOT_PX4,
    MAV_MODE_FLAG_SAFETY_ARMED,
    UNIX_USEC_MIN,
    Announcement,
    Scan,
    VehicleState,
    decode_param_value,
)
from mav_sat.onboard.link.validate import (
    AUTOPILOT_COMPONENT_ID,
    NOT_AUTOPILOT_TYPES,
    WORLD_COMPONENT_ID,
    check_message,
    finite,
)
from mav_sat.onboard.ranging import decode_obstacle_distance

__all__ = [
    "CommandRefused",
    "NoHeartbeat",
    "LinkError",
    "LinkStopped",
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
    "mode_name",
    "APM_BRAKE", "APM_GUIDED", "APM_LAND", "APM_LOITER", "APM_RTL", "APM_STABILIZE",
    "PX4_HOLD", "PX4_LAND", "PX4_OFFBOARD", "PX4_POSCTL", "PX4_RTL",
    "Pending", "answered",
]


#: Telemetry the controller asks for (message name -> Hz, in the autopilot's time), with
#: SET_MESSAGE_INTERVAL only: ArduPilot's REQUEST_DATA_STREAM resets a whole group of
#: messages, so it is never sent.
TELEMETRY_RATES_HZ: dict[str, float] = {
    "GLOBAL_POSITION_INT": 10.0,  # own position (geodetic): the decision state
    "LOCAL_POSITION_NED": 4.0,    # health (the EKF has a position) and velocity
    "ATTITUDE": 10.0,             # heading: body-frame (FRD) scans are rotated with it
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 2.0,
    "HOME_POSITION": 0.5,
    "GPS_GLOBAL_ORIGIN": 0.2,
    "SYSTEM_TIME": 1.0,           # UNIX <-> autopilot clock (team start, UNIX-stamped scans)
}



class VehicleLink(RequestQueue, abc.ABC):
    """One companion computer's link to its autopilot (see module docstring).

    Args:
        url: connection string of the backend (pymavlink: ``udpin:127.0.0.1:14540``,
            ``tcp:host:port``, ``/dev/ttyAMA0,921600`` ...).
        sysid: the autopilot's system id; 0 takes it from the first autopilot HEARTBEAT.
        flavour: expected autopilot, ``"px4"`` or ``"ardupilot"``; None accepts either.
        signing_key: 32-byte MAVLink 2 signing key: sign all sent, accept only signed.
    """

    def __init__(self, url: str, sysid: int, flavour: str | None = None,
                 signing_key: bytes | None = None) -> None:
        if not isinstance(sysid, int) or not 0 <= sysid <= 255:
            raise ValueError(f"autopilot sysid must be an integer in 1..255 (0: from its HEARTBEAT), got {sysid!r}")
        if flavour not in (None, PX4, ARDUPILOT):
            raise ValueError(f"flavour must be 'px4' or 'ardupilot', got {flavour!r}")
        if signing_key is not None and len(signing_key) != 32:
            raise ValueError(f"a MAVLink 2 signing key has 32 bytes, got {len(signing_key)}")
        self.url = url
        self.flavour = flavour
        self.signing_key = signing_key
        self.state = VehicleState(sysid=sysid)
        #: Maps a scan's time_usec onto the autopilot clock and gives the pose at that time: this
        #: link's own state, or, for a separate ranging link, the autopilot link's (map_scans_with).
        self.scan_clock = ScanClock(self.state)
        self.sent: Counter[str] = Counter()
        #: Called in every long wait (connect, wait_healthy): True ends it with LinkStopped.
        self.should_stop: Callable[[], bool] = lambda: False
        self._heartbeat_due_wall = -math.inf
        RequestQueue.__init__(self)

    def map_scans_with(self, autopilot: VehicleState, clock: str = "autopilot") -> None:
        """This link carries a ranging sensor apart from the autopilot: map its scans' times
        onto ``autopilot``'s clock and take their pose and yaw from ``autopilot``'s history
        (:mod:`mav_sat.onboard.link.scan_clock`; ``clock``: what a boot-clock stamp counts from,
        "autopilot" or "sensor")."""
        self.scan_clock = ScanClock(autopilot, clock)

    # -- lifecycle -------------------------------------------------------------------------
    @abc.abstractmethod
    def request_connect(self, timeout_s: float) -> Pending:
        """Open the link; the request is done at the autopilot's first HEARTBEAT (fails with
        :class:`NoHeartbeat` after ``timeout_s`` wall s, naming what to check)."""

    def connect(self, timeout_s: float) -> None:
        """Open the link and wait for the autopilot's HEARTBEAT (raises LinkError)."""
        self.wait(self.request_connect(timeout_s))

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
        """Ask the autopilot for each message at its rate (SET_MESSAGE_INTERVAL only: never
        REQUEST_DATA_STREAM, which resets a whole group on ArduPilot), and for HOME_POSITION
        and GPS_GLOBAL_ORIGIN once."""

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
            if self.should_stop():
                raise LinkStopped(f"stopped while waiting for {', '.join(missing)}")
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
            missing.append("LOCAL_POSITION_NED (the EKF has no position yet)")
        if s.geodetic is None:
            missing.append("GLOBAL_POSITION_INT with a fix")
        if s.home is None:
            missing.append("HOME_POSITION")
        return missing

    # -- commands ----------------------------------------------------------------------------
    @abc.abstractmethod
    def request_arm(self) -> Pending:
        """Arm (ArduCopter: GUIDED first); the state says armed once it is accepted. Fails with
        :class:`CommandRefused` or, unanswered, :class:`LinkError`."""

    def request_disarm(self) -> Pending:
        """Disarm a vehicle on the ground (never forced: an autopilot refuses it in the air)."""
        return failed("disarming", LinkError(f"the {type(self).__name__} backend cannot disarm"))

    @abc.abstractmethod
    def request_takeoff(self, altitude_m: float) -> Pending:
        """Take off to ``altitude_m`` above home (done once accepted, not once there)."""

    @abc.abstractmethod
    def request_offboard_global(self, lat_deg: float, lon_deg: float, rel_alt_m: float) -> Pending:
        """Stream a first (geodetic) setpoint, then switch to PX4 OFFBOARD / ArduPilot GUIDED."""

    @abc.abstractmethod
    def request_offboard(self, north_m: float, east_m: float, down_m: float) -> Pending:
        """As :meth:`request_offboard_global` with a local NED setpoint (relative to the EKF
        origin); for tools and tests."""

    def request_mode(self, px4_main: int, px4_sub: int, apm_mode: int) -> Pending:
        """Switch flight mode (MAV_CMD_DO_SET_MODE, custom mode); backends override."""
        return failed("mode", LinkError(f"the {type(self).__name__} backend cannot set modes"))

    @abc.abstractmethod
    def request_rtl(self) -> Pending:
        """RTL, acknowledged (or repeated, bounded): the emergency's command."""

    @abc.abstractmethod
    def request_land(self) -> Pending:
        """LAND here, acknowledged (or repeated, bounded)."""

    def request_params(self, names: tuple[str, ...], timeout_s: float = 3.0) -> Pending:
        """The autopilot's values of ``names`` (a dict), asked again for the missing ones until
        ``timeout_s`` wall s; a name the autopilot does not answer for is left out."""
        return failed("parameters", LinkError(f"the {type(self).__name__} backend cannot read parameters"))

    def request_set_params(self, values: dict[str, float], timeout_s: float = 3.0) -> Pending:
        """Set parameters (repeated until the autopilot shows each value; fails naming those not
        confirmed within ``timeout_s``)."""
        return failed("parameters", LinkError(f"the {type(self).__name__} backend cannot set parameters"))

    # the blocking forms (tools, tests): wait over the requests
    def arm(self, timeout_s: float = 5.0) -> None:
        """Arm (raises LinkError when refused or not acknowledged)."""
        self.wait(self.request_arm())

    def disarm(self, timeout_s: float = 5.0) -> None:
        """Disarm a vehicle on the ground; raises LinkError when refused."""
        self.wait(self.request_disarm())

    def takeoff(self, altitude_m: float, timeout_s: float = 5.0) -> None:
        """Take off to ``altitude_m`` above home (returns once accepted, not once there)."""
        self.wait(self.request_takeoff(altitude_m))

    def start_offboard_global(self, lat_deg: float, lon_deg: float, rel_alt_m: float,
                              timeout_s: float = 5.0) -> None:
        """Stream a first (geodetic) setpoint, then switch to PX4 OFFBOARD / ArduPilot GUIDED."""
        self.wait(self.request_offboard_global(lat_deg, lon_deg, rel_alt_m))

    def start_offboard(self, north_m: float, east_m: float, down_m: float, timeout_s: float = 5.0) -> None:
        """As :meth:`start_offboard_global` with a local NED setpoint; for tools and tests."""
        self.wait(self.request_offboard(north_m, east_m, down_m))

    @abc.abstractmethod
    def send_position_global(self, lat_deg: float, lon_deg: float, rel_alt_m: float,
                             vel_ned_m_s: tuple[float, float, float] | None = None) -> None:
        """One SET_POSITION_TARGET_GLOBAL_INT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (altitude above
        home, m), position only or with a velocity feed-forward ``(vn, ve, vd)`` m/s; yaw is
        left to the autopilot (ArduCopter turns toward each new target)."""

    @abc.abstractmethod
    def send_position_ned(self, north_m: float, east_m: float, down_m: float) -> None:
        """One SET_POSITION_TARGET_LOCAL_NED (position only, MAV_FRAME_LOCAL_NED: relative to
        the EKF origin, not home); for tools and tests, the controller does not use it."""

    def send_heartbeat_if_due(self, wall_now_s: float | None = None) -> bool:
        """The companion's own HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER) once a wall-clock second:
        PX4 notices a mission computer by it. Returns whether one was sent."""
        now = time.monotonic() if wall_now_s is None else wall_now_s
        if now < self._heartbeat_due_wall:
            return False
        self._heartbeat_due_wall = now + 1.0
        self._send_heartbeat()
        self.sent["HEARTBEAT"] += 1
        return True

    @abc.abstractmethod
    def _send_heartbeat(self) -> None:
        """Send one companion HEARTBEAT (type ONBOARD_CONTROLLER, autopilot INVALID)."""

    def set_mode(self, px4_main: int, px4_sub: int, apm_mode: int, timeout_s: float = 3.0) -> None:
        """Switch flight mode (raises LinkError when refused)."""
        self.wait(self.request_mode(px4_main, px4_sub, apm_mode))

    # -- parameters ------------------------------------------------------------------------
    @property
    def companion_sysid(self) -> int:
        """The system id this link speaks as (the companion's own: the vehicle's, once known)."""
        return self.state.sysid

    def read_params(self, names: tuple[str, ...], timeout_s: float = 3.0) -> dict[str, float]:
        """The blocking :meth:`request_params`. Raises LinkStopped on a signal."""
        return dict(self.wait(self.request_params(names, timeout_s)))

    def set_params(self, values: dict[str, float], timeout_s: float = 3.0) -> None:
        """The blocking :meth:`request_set_params`."""
        self.wait(self.request_set_params(values, timeout_s))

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
            if (why == "wrong_sysid" and msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1
                    and msg.type not in NOT_AUTOPILOT_TYPES):
                s.other_autopilots.add(int(msg.get_srcSystem()))
            return None
        mtype = msg.get_type()
        s.received[mtype] += 1
        if mtype == "HEARTBEAT":
            if msg.get_srcComponent() != AUTOPILOT_COMPONENT_ID or msg.type in NOT_AUTOPILOT_TYPES:
                return None
            if s.sysid == 0:
                s.sysid = int(msg.get_srcSystem())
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
            t = msg.time_boot_ms / 1000.0
            s.advance_time(t)
            s.geodetic = (msg.lat / 1e7, msg.lon / 1e7, msg.alt / 1000.0, msg.relative_alt / 1000.0)
            s.geodetic_time_s = t
            s._record_pose()
        elif mtype == "ATTITUDE":
            s.advance_time(msg.time_boot_ms / 1000.0)
            s.yaw_rad = float(msg.yaw) % (2.0 * math.pi)
        elif mtype == "HOME_POSITION":
            s.home = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
            if finite(msg.x, msg.y, msg.z):
                s.home_local_ned = (float(msg.x), float(msg.y), float(msg.z))
        elif mtype == "GPS_GLOBAL_ORIGIN":
            s.ekf_origin = (msg.latitude / 1e7, msg.longitude / 1e7, msg.altitude / 1000.0)
        elif mtype == "SYSTEM_TIME":
            if msg.time_unix_usec >= UNIX_USEC_MIN:  # 0 until the autopilot has GPS time
                s.advance_time(msg.time_boot_ms / 1000.0)
                s.unix_minus_boot_s = msg.time_unix_usec / 1e6 - msg.time_boot_ms / 1000.0
        elif mtype == "TIMESYNC":
            sent = s.timesync_sent.pop(int(msg.ts1), None)
            if sent is not None and msg.tc1 > 0:  # the autopilot's answer to one of ours
                unix_sent, mono_sent = sent
                rtt = time.monotonic() - mono_sent
                s.timesync_unix_minus_boot_s = unix_sent + rtt / 2.0 - msg.tc1 / 1e9
        elif mtype == "EXTENDED_SYS_STATE":
            s.landed_state = int(msg.landed_state)
        elif mtype == "COMMAND_ACK":
            s.ack[int(msg.command)] = int(msg.result)
            if self.requests:  # delivered to the request of that command id at the end of the poll
                self._acks.append((int(msg.command), int(msg.result)))
        elif mtype == "PARAM_VALUE":
            name = msg.param_id.decode("ascii", "replace") if isinstance(msg.param_id, bytes) else str(msg.param_id)
            value = decode_param_value(float(msg.param_value), int(msg.param_type), s.flavour == PX4)
            if finite(value):
                s.params[name.rstrip("\x00")] = value
                s.param_types[name.rstrip("\x00")] = int(msg.param_type)
            else:
                s.dropped["non_finite"] += 1
        elif mtype == "OBSTACLE_DISTANCE":
            return self._scan(msg)
        elif mtype == "NAMED_VALUE_INT":
            name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
            return Announcement(name.rstrip("\x00"), int(msg.value), msg.time_boot_ms / 1000.0,
                                msg.get_srcSystem(), msg.get_srcComponent())
        return None

    def _scan(self, msg: Any) -> Scan | None:
        """A ranging scan on the autopilot clock, with the vehicle's pose at its time, through
        ``scan_clock`` (the same mapping on the autopilot link and on a separate one): the
        scan's ``time_usec`` never moves the autopilot clock; UNIX time (ArduPilot's reading) is
        mapped through SYSTEM_TIME / TIMESYNC, else this computer's clock (counted
        ``scan_time_unmapped``); a boot time is the autopilot's or the sensor's own
        (``scan_clock.clock``). A body-frame (FRD) scan is rotated by the yaw at its time;
        without a known yaw it is dropped (``no_yaw``), and without an autopilot time at all
        (``no_autopilot_time``)."""
        s = self.state
        clock = self.scan_clock
        t, how = clock.map(int(msg.time_usec))
        if t is None:
            s.dropped["scan_" + how] += 1
            return None
        if how == "unix_local":
            s.dropped["scan_time_unmapped"] += 1
        pose = clock.pose_at(t)
        scan = decode_obstacle_distance(msg, yaw_rad=pose[3] if pose is not None else clock.yaw_at(t))
        if not scan.ok:
            s.dropped["no_yaw" if "yaw" in scan.rejected else "bad_scan"] += 1
            return None
        return Scan(t, np.array(scan.returns, dtype=np.float64), decoded=scan, pose=pose)
