"""The pymavlink backend of :class:`~mav_sat.onboard.link.base.VehicleLink` (core install).

Connection strings in pymavlink's form (``udpin:127.0.0.1:14540``: the autopilot sends to us,
PX4 SITL's offboard link; ``udpout:host:port``, ``tcp:host:port``, a serial device
``/dev/ttyAMA0,921600``) or as mavsdk URLs (``udpin://0.0.0.0:14540``, ``serial:///dev/ttyAMA0:921600``),
checked and translated by :func:`~mav_sat.onboard.link.validate.connection_for`. Every message
leaves through pymavlink's generated ``*_send`` methods; nothing here packs bytes.

Commands are requests under MAVLink's command protocol (:mod:`mav_sat.onboard.link.requests`):
a COMMAND_LONG, matched by the COMMAND_ACK of its command id, sent again with the confirmation
field one higher when none came within a second, five copies at most; every ``poll`` advances
them, nothing waits. Setpoints are SET_POSITION_TARGET_GLOBAL_INT in
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT (6) with type_mask 0x0DF8 (position only) or 0x0DC0
(position + velocity feed-forward): geodetic, so the autopilot's EKF origin never matters.
Mode changes are MAV_CMD_DO_SET_MODE with ``param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED`` and
the flavour's mode numbers. Telemetry is asked for with MAV_CMD_SET_MESSAGE_INTERVAL only.
ArduCopter is switched to GUIDED *before* arming (it skips its throttle checks only for
MAVLink arming in GUIDED), then NAV_TAKEOFF. Every ``poll`` also sends the companion's own
1 Hz HEARTBEAT (MAV_TYPE_ONBOARD_CONTROLLER).

Signing: with a key, ``setup_signing(key, sign_outgoing=True)`` and an
``allow_unsigned_callback`` that refuses everything, so unsigned or wrongly signed frames
never reach the controller (pymavlink's robust parser turns them into BAD_DATA, counted).
"""

from __future__ import annotations

import logging
import math
import select
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from mav_sat.onboard.link.base import (
    APM_BRAKE,
    APM_GUIDED,
    ARDUPILOT,
    PX4,
    TELEMETRY_RATES_HZ,
    Announcement,
    CommandRefused,
    LinkError,
    NoHeartbeat,
    Scan,
    VehicleLink,
)
from mav_sat.onboard.link.pymavlink_requests import Offboard, ParamRead, ParamSet
from mav_sat.onboard.link.requests import CommandRequest, FirstHeartbeat, Pending, Sequence, answered
from mav_sat.onboard.link.validate import connection_for, parse_connection

log = logging.getLogger(__name__)

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512
MAV_RESULT_ACCEPTED = 0
#: MAV_RESULT TEMPORARILY_REJECTED, DENIED, FAILED: refusals that may pass later.
RETRIABLE_RESULTS = (1, 2, 4)
MAV_RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                    5: "IN_PROGRESS", 6: "CANCELLED"}
MAV_FRAME_LOCAL_NED = 1
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
POSITION_ONLY_MASK = 0x0DF8
POSITION_VELOCITY_MASK = 0x0DC0
CUSTOM_MODE_ENABLED = 1
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
#: Message ids of the streams we ask for.
MESSAGE_IDS = {"HEARTBEAT": 0, "SYS_STATUS": 1, "SYSTEM_TIME": 2, "GPS_RAW_INT": 24, "ATTITUDE": 30,
               "LOCAL_POSITION_NED": 32, "GLOBAL_POSITION_INT": 33, "GPS_GLOBAL_ORIGIN": 49,
               "HOME_POSITION": 242, "EXTENDED_SYS_STATE": 245}
MAX_MESSAGES_PER_POLL = 2000


def _reject_unsigned(_mav: Any, _msg_id: int) -> bool:
    return False


def _accept_unsigned(_mav: Any, _msg_id: int) -> bool:
    return True


def mavlink2_connection(url: str, source_system: int, source_component: int,
                        signing_key: bytes | None = None, accept_unsigned: bool = False,
                        signing_timestamp: int | None = None, **kwargs: Any) -> Any:
    """A pymavlink connection that speaks MAVLink 2 from the first byte, optionally signed.

    ``mavlink_connection`` starts in MAVLink 1 unless the ``MAVLINK20`` environment variable is
    set, and its automatic switch on the first MAVLink 2 frame builds a new encoder that has
    lost the signing key; so the MAVLink 2 encoder is installed here, before anything is read.

    With a key, everything sent is signed and only correctly signed frames are accepted, unless
    ``accept_unsigned`` (for an autopilot that does not sign, e.g. PX4 before v1.18: an
    explicit choice, never the default). ``signing_timestamp`` is the first outgoing signing
    timestamp (10 us units since 2015; None: this computer's clock). A receiver refuses a new
    stream whose timestamp is more than a minute behind its own, and pymavlink adopts the
    newest timestamp it accepts. ``url`` may be any form that
    :func:`~mav_sat.onboard.link.validate.parse_connection` reads.
    """
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import ardupilotmega as mavlink2

    url = connection_for("pymavlink", url)  # a UsageError (one line, exit 2) for a malformed string
    conn = mavutil.mavlink_connection(url, source_system=source_system, source_component=source_component,
                                      dialect="ardupilotmega", **kwargs)
    conn.mav = mavlink2.MAVLink(conn, srcSystem=source_system, srcComponent=source_component)
    conn.WIRE_PROTOCOL_VERSION = "2.0"
    conn.first_byte = False  # no automatic protocol switch: it would drop the signing setup
    conn.mav.robust_parsing = True
    if signing_key is not None:
        conn.setup_signing(signing_key, sign_outgoing=True, initial_timestamp=signing_timestamp,
                           allow_unsigned_callback=_accept_unsigned if accept_unsigned else _reject_unsigned)
    return conn


def read_messages(conn: Any, handle: Callable[[Any], str], dropped: Counter[str], url: str = "",
                  limit: int = MAX_MESSAGES_PER_POLL) -> None:
    """Read every message that has arrived on ``conn`` (at most ``limit``), without waiting.

    ``handle(msg)`` returns "" to accept or the reason to drop; reasons other than "dropped"
    (the handler counted it itself) are counted in ``dropped``, as are frames pymavlink cannot
    parse. pymavlink's udpin sends to every address it ever heard from: an address whose first
    datagram was not accepted is not a client, so it is forgotten and gets none of our traffic.
    """
    clients: Any = getattr(conn, "clients", None)
    udpin = isinstance(clients, set)
    for _ in range(limit):
        known = set(clients) if udpin else None
        try:
            msg = conn.recv_msg()
        except Exception as exc:  # noqa: BLE001 - a hostile frame must not kill the loop
            dropped["parse_error"] += 1
            log.debug("parse error on %s: %r", url, exc)
            msg = None
        why = "no_message" if msg is None else handle(msg)
        if why and known is not None:
            for addr in clients - known:
                clients.discard(addr)
                conn.clients_last_alive.pop(addr, None)
        if msg is None:
            return
        if why and why != "dropped":
            dropped[why] += 1


class PymavlinkLink(VehicleLink):
    """pymavlink link to one autopilot.

    Args (beyond :class:`VehicleLink`'s):
        source_system, source_component: our own ids (default: the vehicle's sysid -- once
            known, when ``sysid`` is 0 -- and MAV_COMP_ID_ONBOARD_COMPUTER2, 192: a companion
            computer on the vehicle; PX4 counts a companion by an ONBOARD_CONTROLLER
            HEARTBEAT from its own system).
        baud: serial speed when ``url`` is a serial device without ``,BAUD``.
        accept_unsigned: with a key, still accept unsigned frames (an autopilot that does
            not sign); refused by default.

    Signing clock: our signing timestamp starts at 0 and follows the autopilot's (pymavlink
    adopts the newest timestamp it accepts), and nothing is sent before its first HEARTBEAT.
    ArduPilot's signing clock is its stored timestamp + 60 s until it has GPS time, which may
    lie far behind this computer's clock: a receiver starting from its own clock would refuse
    the autopilot's stream as more than a minute old, and an autopilot refuses ours when it is.

    Threads: ``send_lock`` (re-entrant) is held around every frame sent and around reading, so
    a second thread may send (the controller's setpoint sender,
    :class:`~mav_sat.onboard.controller.setpoints.SetpointStream`): pymavlink's sequence number,
    signing timestamp (which reading moves too) and udpin client set are shared by both.
    """

    def __init__(self, url: str, sysid: int, flavour: str | None = None,
                 signing_key: bytes | None = None, source_system: int | None = None,
                 source_component: int = 192, baud: int = 921600, accept_unsigned: bool = False) -> None:
        super().__init__(connection_for("pymavlink", url), sysid, flavour, signing_key)
        self.accept_unsigned = accept_unsigned
        self._own_source_system = source_system is None
        self.source_system = (sysid or 255) if source_system is None else source_system
        self.source_component = source_component
        self.baud = baud
        self.conn: Any = None
        # On udpout nothing reaches us until we send: our HEARTBEAT goes out before the
        # autopilot's first one (unsigned only: a signed frame before we know the autopilot's
        # signing clock would be refused, see the signing clock above).
        target = parse_connection(self.url)
        self._speaks_first = target.transport == "udp" and target.direction == "out" and signing_key is None
        self._t0 = time.monotonic()
        self.bad_data = 0
        self.send_lock = threading.RLock()

    # -- lifecycle -------------------------------------------------------------------------
    def open(self) -> None:
        """Open the connection without waiting for anything (for listen-only links)."""
        if self.conn is not None:
            return
        try:
            self.conn = mavlink2_connection(self.url, self.source_system, self.source_component,
                                            self.signing_key, accept_unsigned=self.accept_unsigned,
                                            signing_timestamp=0, baud=self.baud, autoreconnect=True)
        except Exception as exc:  # pymavlink raises many kinds for a bad URL / busy port
            raise LinkError(f"cannot open MAVLink connection {self.url!r}: {exc}") from exc
        mav, lock = self.conn.mav, self.send_lock
        raw_send = mav.send

        def locked_send(*args: Any, **kwargs: Any) -> Any:  # every *_send of pymavlink ends here
            with lock:
                return raw_send(*args, **kwargs)

        mav.send = locked_send

    def request_connect(self, timeout_s: float) -> Pending:
        self.open()
        return self.track(FirstHeartbeat(self, timeout_s))

    def _connected(self) -> None:
        """The first HEARTBEAT came: speak as the vehicle's companion, check the flavour."""
        if self._own_source_system and self.source_system != self.state.sysid:
            self.source_system = self.state.sysid  # learnt from its HEARTBEAT: speak as its companion
            self.conn.mav.srcSystem = self.state.sysid
        fl = self.state.flavour
        if self.flavour is not None and fl is not None and fl != self.flavour:
            raise LinkError(f"vehicle {self.state.sysid} on {self.url} is a {fl} autopilot but the "
                            f"controller is configured for {self.flavour} (--flavour)")
        if self.flavour is None:
            self.flavour = fl or PX4
        log.info("connected to system %d (%s) on %s", self.state.sysid, self.flavour, self.url)

    def _no_heartbeat(self, timeout_s: float) -> NoHeartbeat:
        who = f"system {self.state.sysid}" if self.state.sysid else "any autopilot"
        others = sorted(self.state.other_autopilots)
        if others:
            return NoHeartbeat(
                f"no HEARTBEAT from {who} on {self.url} within {timeout_s} s, but autopilot "
                f"system(s) {others} are there: set the controller's autopilot_sysid to "
                f"{others[0]} (--autopilot-sysid {others[0]}; -1 takes the first one heard), "
                f"or the autopilot's MAV_SYS_ID (PX4) / SYSID_THISMAV (ArduPilot) to {self.state.sysid}")
        return NoHeartbeat(f"no HEARTBEAT from {who} component 1 on "
                           f"{self.url} within {timeout_s} s; is the autopilot (sitl) running, "
                           "and is the port / signing key right?")

    def close(self) -> None:
        if self.conn is not None:
            try:
                self.conn.close()
            finally:
                self.conn = None

    def fileno(self) -> int:
        return int(self.conn.fd)

    def poll(self, timeout_s: float) -> list[Scan | Announcement]:
        if self.conn is None:
            raise LinkError("link not open; call connect() first")
        events: list[Scan | Announcement] = []
        if self.state.heartbeat_wall_s is not None:  # only once we know whom we speak to
            if self.send_heartbeat_if_due() and self.state.unix_minus_boot_s is None:
                self._send_timesync()
        elif self._speaks_first:  # udpout: the autopilot learns where we are from what we send
            self.send_heartbeat_if_due()
        if timeout_s > 0:
            try:
                select.select([self.conn.fd], [], [], timeout_s)
            except (OSError, ValueError):
                time.sleep(min(timeout_s, 0.01))
        def handle(msg: Any) -> str:
            before = sum(self.state.dropped.values())
            ev = self._accept(msg)
            if ev is not None:
                events.append(ev)
            return "" if sum(self.state.dropped.values()) == before else "dropped"

        with self.send_lock:
            read_messages(self.conn, handle, self.state.dropped, url=self.url)
        self._service_requests()
        return events

    # -- sending ---------------------------------------------------------------------------
    def _boot_ms(self) -> int:
        return int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF

    def _command(self, cmd: int, *params: float, confirmation: int = 0) -> None:
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        self.conn.mav.command_long_send(self.state.sysid, 1, cmd, confirmation, *p)
        self.sent["COMMAND_LONG"] += 1

    def request_command(self, what: str, cmd: int, *params: float,
                        on_refusal: Callable[[Any, float], bool | None] | None = None,
                        max_sends: int | None = None) -> CommandRequest:
        """``cmd`` under the command protocol (:class:`~mav_sat.onboard.link.requests.CommandRequest`);
        a refusal fails it with :class:`CommandRefused`, silence with :class:`LinkError`."""
        sysid = self.state.sysid

        def refused(result: int, message: str) -> Exception:
            return CommandRefused(f"{message} by system {sysid}", what, result, result in RETRIABLE_RESULTS)

        def no_answer(message: str) -> Exception:
            return LinkError(f"{message} from system {sysid}: is the link up?")
        kw = {} if max_sends is None else {"max_sends": max_sends}
        req = CommandRequest(what, cmd, lambda conf: self._command(cmd, *params, confirmation=conf), refused,
                             no_answer, on_refusal, **kw)
        self.track(req)
        return req

    def command(self, cmd: int, *params: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG until acknowledged; returns the MAV_RESULT (raises LinkError when none came)."""
        req = self.request_command(f"command {cmd}", cmd, *params, on_refusal=lambda r, now: True)
        self.wait(req)
        return req.results[-1]

    def _send_timesync(self) -> None:
        """TIMESYNC request (tc1 0, ts1 our monotonic ns), once a second while the autopilot
        has no UNIX time of its own: its answer maps our UNIX clock onto its boot clock."""
        s = self.state
        ts1 = time.monotonic_ns()
        s.timesync_sent = {k: v for k, v in s.timesync_sent.items() if ts1 - k < 5_000_000_000}
        s.timesync_sent[ts1] = (time.time(), ts1 / 1e9)
        self.conn.mav.timesync_send(0, ts1)
        self.sent["TIMESYNC"] += 1

    def _send_heartbeat(self) -> None:
        self.conn.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)

    def request_telemetry(self, rates_hz: dict[str, float] = TELEMETRY_RATES_HZ) -> None:
        for name, hz in rates_hz.items():
            mid = MESSAGE_IDS.get(name)
            if mid is None or hz < 0:
                continue
            # interval -1 switches a stream off
            self._command(MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz if hz > 0 else -1)
        self._command(MAV_CMD_REQUEST_MESSAGE, MESSAGE_IDS["HOME_POSITION"])
        self._command(MAV_CMD_REQUEST_MESSAGE, MESSAGE_IDS["GPS_GLOBAL_ORIGIN"])

    def request_mode(self, px4_main: int, px4_sub: int, apm_mode: int, max_sends: int | None = None) -> CommandRequest:
        if self.flavour == ARDUPILOT:
            return self.request_command(f"mode {apm_mode}", MAV_CMD_DO_SET_MODE, CUSTOM_MODE_ENABLED, apm_mode,
                                        max_sends=max_sends)
        return self.request_command(f"mode {px4_main}/{px4_sub}", MAV_CMD_DO_SET_MODE, CUSTOM_MODE_ENABLED,
                                    px4_main, px4_sub, max_sends=max_sends)

    @property
    def companion_sysid(self) -> int:
        return int(self.source_system)

    def request_params(self, names: tuple[str, ...], timeout_s: float = 3.0) -> Pending:
        return self.track(ParamRead(self, names, timeout_s))

    def request_set_params(self, values: dict[str, float], timeout_s: float = 3.0) -> Pending:
        return self.track(ParamSet(self, values, timeout_s))

    def _guided_first(self) -> Pending | None:
        """ArduCopter: GUIDED, unless it is in GUIDED already (None: nothing to ask)."""
        if self.flavour == ARDUPILOT and self.state.custom_mode != APM_GUIDED:
            return self.request_mode(4, 3, APM_GUIDED)
        return None

    def request_arm(self) -> Pending:
        """Arm; ArduCopter first goes to GUIDED (its throttle checks are skipped only for
        MAVLink arming in GUIDED: never arm it in a manual-throttle mode). The state says
        armed from the acknowledgement on (the next HEARTBEAT, up to 1 s later, says it
        again): a signal in that second must still land the vehicle, not leave it climbing."""
        if self.state.armed:
            return answered("arming", lambda: None)

        def armed(_: Any) -> None:
            self.state.armed = True
        return self.track(Sequence("arming", [
            lambda _: self.request_mode(4, 3, APM_GUIDED) if self.flavour == ARDUPILOT else None,
            lambda _: self.request_command("arming", MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
            armed]))

    def request_disarm(self) -> Pending:
        def disarmed(_: Any) -> None:
            self.state.armed = False
        return self.track(Sequence("disarming", [
            lambda _: self.request_command("disarming", MAV_CMD_COMPONENT_ARM_DISARM, 0.0), disarmed]))

    def request_takeoff(self, altitude_m: float) -> Pending:
        """NAV_TAKEOFF (ArduCopter: in GUIDED, param7 above home; PX4: param7 AMSL). A refusal
        while the vehicle climbs or flies already is the answer to a repeat whose first copy was
        accepted (its acknowledgement lost): taken as accepted, looked at for up to 1 s."""
        if not (math.isfinite(altitude_m) and altitude_m > 0):
            raise ValueError(f"takeoff altitude must be > 0 m, got {altitude_m!r}")

        def climbing(req: Any, now: float) -> bool | None:
            s = self.state
            if s.landed_state in (2, 3) or (s.geodetic is not None and s.geodetic[3] > 0.3):
                return True
            return False if now - req.refused_wall_s < 1.0 else None
        if self.flavour == ARDUPILOT:
            return self.track(Sequence("takeoff", [
                lambda _: self._guided_first(),
                lambda _: self.request_command("takeoff", MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, 0, 0, altitude_m,
                                               on_refusal=climbing)]))
        home = self.state.home or self.state.geodetic
        if home is None:
            raise LinkError("PX4 takeoff needs the home altitude (no HOME_POSITION yet)")
        return self.request_command("takeoff", MAV_CMD_NAV_TAKEOFF, -1, 0, 0, math.nan, math.nan, math.nan,
                                    home[2] + altitude_m, on_refusal=climbing)

    def request_offboard_global(self, lat_deg: float, lon_deg: float, rel_alt_m: float) -> Pending:
        return self._request_offboard(lambda: self.send_position_global(lat_deg, lon_deg, rel_alt_m))

    def request_offboard(self, north_m: float, east_m: float, down_m: float) -> Pending:
        return self._request_offboard(lambda: self.send_position_ned(north_m, east_m, down_m))

    def _request_offboard(self, send: Callable[[], None]) -> Pending:
        """ArduCopter: GUIDED (if not already), then the first target. PX4: stream the target
        (> 2 Hz) for 0.6 s, then OFFBOARD, streaming on until it is accepted (``pymavlink_requests.Offboard``)."""
        if self.flavour == ARDUPILOT:
            return self.track(Sequence("offboard", [lambda _: self._guided_first(),
                                                    lambda _: answered("first target", send)]))
        return self.track(Offboard(self, send))

    def request_rtl(self) -> Pending:
        return self.request_command("RTL", MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def request_land(self) -> Pending:
        if self.flavour == ARDUPILOT:
            return self.request_command("LAND", MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, 0, 0, 0)
        return self.request_command("LAND", MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

    def send_position_global(self, lat_deg: float, lon_deg: float, rel_alt_m: float,
                             vel_ned_m_s: tuple[float, float, float] | None = None) -> None:
        vn, ve, vd = vel_ned_m_s if vel_ned_m_s is not None else (0.0, 0.0, 0.0)
        self.conn.mav.set_position_target_global_int_send(
            self._boot_ms(), self.state.sysid, 1, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
            POSITION_ONLY_MASK if vel_ned_m_s is None else POSITION_VELOCITY_MASK,
            int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)), float(rel_alt_m),
            float(vn), float(ve), float(vd), 0.0, 0.0, 0.0, 0.0, 0.0)
        self.sent["SET_POSITION_TARGET_GLOBAL_INT"] += 1

    def send_position_ned(self, north_m: float, east_m: float, down_m: float) -> None:
        self.conn.mav.set_position_target_local_ned_send(
            self._boot_ms(), self.state.sysid, 1, MAV_FRAME_LOCAL_NED, POSITION_ONLY_MASK,
            float(north_m), float(east_m), float(down_m), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.sent["SET_POSITION_TARGET_LOCAL_NED"] += 1

    def hold(self) -> None:
        if self.flavour == ARDUPILOT:
            self._command(MAV_CMD_DO_SET_MODE, CUSTOM_MODE_ENABLED, APM_BRAKE)
        else:
            self._command(MAV_CMD_DO_SET_MODE, CUSTOM_MODE_ENABLED, 4, 3)

    def return_to_launch(self) -> None:
        self._command(MAV_CMD_NAV_RETURN_TO_LAUNCH)

    def land(self) -> None:
        if self.flavour == ARDUPILOT:
            self._command(MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, 0, 0, 0)
        else:
            self._command(MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)

