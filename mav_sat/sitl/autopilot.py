"""The MAVLink face of one vehicle: validates what comes in, streams telemetry out.

Incoming messages are validated here, where they enter: target system and component, finite
values, sane ranges, supported frames and type masks. Only then does the persona see them.
Everything rejected is counted by reason (``self.rejected``).

Telemetry is pushed unprompted on each of the vehicle's links (offboard and ground station),
with per-link rates in simulated Hz that SET_MESSAGE_INTERVAL (both personas) and
REQUEST_DATA_STREAM (ArduPilot persona) change for the link the request came in on.

Local NED of vehicle ``i``: origin at its *EKF origin* ``origin_xy`` (not home, as on real
autopilots; ``--ekf-origin-east-m/--ekf-origin-north-m`` from home); ``north = y - origin_y``,
``east = x - origin_x``, ``down = -alt`` (area frame ``x`` east, ``y`` north). GPS_GLOBAL_ORIGIN
gives the origin; HOME_POSITION.x/y/z is home relative to it on PX4 and 0 on ArduPilot (as
the real ones). Geodetic through ``mav_sat.sitl.geodesy``. The ArduPilot persona streams nothing but
HEARTBEAT until asked (a stock ArduCopter); the PX4 persona streams by default.
"""

from __future__ import annotations

import math
from collections import Counter
from typing import Any

from mav_sat._util.validate import lat_lon_in_range
from mav_sat.sitl.config import FaultSpec, SitlConfig
from mav_sat.sitl.geodesy import AreaGeodesy
from mav_sat.sitl.link import Addr, Link, Sender
from mav_sat.sitl.personas.ardupilot import ArduPilotPersona
from mav_sat.sitl.personas.base import (
    ACCEPTED,
    DENIED,
    UNSUPPORTED,
    Now,
    Persona,
    Setpoint,
    param_from_wire,
    param_to_wire,
)
from mav_sat.sitl.personas.px4 import Px4Persona

# message ids
HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT, ATTITUDE = 0, 1, 2, 24, 30
LOCAL_POSITION_NED, GLOBAL_POSITION_INT, GPS_GLOBAL_ORIGIN = 32, 33, 49
AUTOPILOT_VERSION, HOME_POSITION, EXTENDED_SYS_STATE = 148, 242, 245
PARAM_VALUE, PROTOCOL_VERSION = 22, 300
STREAMED = (HEARTBEAT, SYS_STATUS, SYSTEM_TIME, GPS_RAW_INT, ATTITUDE, LOCAL_POSITION_NED, GLOBAL_POSITION_INT,
            GPS_GLOBAL_ORIGIN, HOME_POSITION, EXTENDED_SYS_STATE)
#: Default telemetry rates (simulated Hz) per persona.
DEFAULT_RATES_HZ = {
    "px4": {HEARTBEAT: 1.0, SYS_STATUS: 1.0, SYSTEM_TIME: 1.0, GPS_RAW_INT: 2.0, ATTITUDE: 10.0,
            LOCAL_POSITION_NED: 10.0, GLOBAL_POSITION_INT: 5.0, GPS_GLOBAL_ORIGIN: 0.1, HOME_POSITION: 0.5,
            EXTENDED_SYS_STATE: 2.0},
    # a stock ArduCopter (its MAVn_* stream rates default to 0): HEARTBEAT only, until asked
    "ardupilot": {HEARTBEAT: 1.0},
}
#: ``--apm-streams configured``: an ArduCopter whose stream-rate parameters are set
#: (MAVn_EXT_STAT 2, POSITION 10, EXTRA1 4, EXTRA3 2 ...), as a user of a client that asks for
#: nothing itself (mavsdk 4.1) must set them.
APM_CONFIGURED_RATES_HZ = {HEARTBEAT: 1.0, SYS_STATUS: 2.0, SYSTEM_TIME: 2.0, GPS_RAW_INT: 2.0, ATTITUDE: 4.0,
                           LOCAL_POSITION_NED: 10.0, GLOBAL_POSITION_INT: 10.0, GPS_GLOBAL_ORIGIN: 2.0,
                           HOME_POSITION: 0.5, EXTENDED_SYS_STATE: 1.0}
#: REQUEST_DATA_STREAM groups (ArduPilot).
DATA_STREAMS = {1: (), 2: (SYS_STATUS, GPS_RAW_INT, GPS_GLOBAL_ORIGIN), 3: (),
                6: (LOCAL_POSITION_NED, GLOBAL_POSITION_INT),
                10: (ATTITUDE,), 11: (), 12: ()}

# MAV_CMD handled here rather than by the persona
CMD_REQUEST_MESSAGE, CMD_SET_MESSAGE_INTERVAL = 512, 511
CMD_REQUEST_AUTOPILOT_CAPABILITIES, CMD_GET_HOME_POSITION = 520, 410
CMD_DO_REPOSITION = 192

SENSORS = (1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768
           | (1 << 20) | (1 << 21) | (1 << 25) | (1 << 28))  # ... GEOFENCE, AHRS, BATTERY, PREARM_CHECK
CAPABILITIES = 2 | 4 | 8 | 128 | 256 | 4096 | 8192  # PARAM_FLOAT, MISSION_INT, COMMAND_INT, SET_POS_*, MAVLINK2
# SET_POSITION_TARGET type_mask bits
POS_IGNORE, VEL_IGNORE, YAW_IGNORE = 0x7, 0x38, 0x400
FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 1, 7, 8, 9
FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 0, 3, 5, 6
MAX_SPEED_SETPOINT_M_S = 50.0


class Autopilot:
    """One simulated autopilot (sysid ``index + 1``, component 1).

    Args:
        index: Vehicle index.
        cfg: The sitl configuration.
        persona: The vehicle's persona (it holds the vehicle).
        geo: Area geodesy.
        links: The vehicle's links: ``{"offboard": link, "gcs": shared ground link}``.
        signing_key: Signs outgoing messages when given.
    """

    def __init__(self, index: int, cfg: SitlConfig, persona: Persona, geo: AreaGeodesy,
                 links: dict[str, Link], clock: Any, signing_key: bytes | None) -> None:
        self.index = index
        self.sysid = index + 1
        self.cfg = cfg
        self.persona = persona
        self.v = persona.v
        self.geo = geo
        self.links = links
        self.clock = clock
        # per-vehicle faults on the shared ground-station link (None: the link's own)
        self.route_faults: dict[str, FaultSpec | None] = {
            k: (cfg.fault_for(k, index) if k == "gcs" else None) for k in links}
        self.out = Sender(self.sysid, 1, [(link, self.route_faults[k], None) for k, link in links.items()],
                          lambda: clock.now_s, signing_key, link_id=self.sysid)
        rates = (APM_CONFIGURED_RATES_HZ if persona.name == "ardupilot" and cfg.apm_streams == "configured"
                 else DEFAULT_RATES_HZ[persona.name])
        self.default_interval = {m: clock.ticks_for(1.0 / hz) for m, hz in rates.items()}
        # per link: message id -> interval in ticks (0 = off); next due tick
        self.interval: dict[str, dict[int, int]] = {k: dict(self.default_interval) for k in links}
        self.next_due: dict[str, dict[int, int]] = {k: {m: 0 for m in STREAMED} for k in links}
        self._next_any_due = 0
        self.heartbeat_killed_at: float | None = None
        for i, t in cfg.kill_heartbeat:
            if i == index:
                self.heartbeat_killed_at = t
        self.rejected: Counter[str] = Counter()
        self.accepted = 0
        home_amsl = geo.to_geodetic(self.v.home_xy[0], self.v.home_xy[1], 0.0)[2]
        if isinstance(persona, Px4Persona):
            persona.home_amsl_m = home_amsl
        persona.refuse_arming_for(cfg.arm_refuse_s)
        persona.configure_layer(cfg.flight_alt_m + index * cfg.alt_layer_m)

    # -- incoming -----------------------------------------------------------------------
    def addressed_to_me(self, msg: Any, broadcast_ok: bool = False) -> bool:
        ts = getattr(msg, "target_system", None)
        tc = getattr(msg, "target_component", 0)
        if ts == self.sysid or (broadcast_ok and ts == 0):
            if tc in (0, 1):
                return True
        self.rejected["wrong_target"] += 1
        return False

    def handle(self, msg: Any, link_kind: str, addr: Addr, now: Now) -> None:
        """Validate and act on one message from ``addr`` on link ``link_kind``."""
        t = msg.get_type()
        link = self.links[link_kind]
        if t in ("COMMAND_LONG", "COMMAND_INT"):
            if self.addressed_to_me(msg):
                self._command(msg, t == "COMMAND_INT", link, addr, now)
        elif t in ("SET_POSITION_TARGET_LOCAL_NED", "SET_POSITION_TARGET_GLOBAL_INT"):
            if self.addressed_to_me(msg):
                sp = self._setpoint(msg, t == "SET_POSITION_TARGET_GLOBAL_INT")
                if sp is not None:
                    self.accepted += 1
                    self.persona.on_setpoint(sp, now)
        elif t == "SET_MODE":
            if self.addressed_to_me(msg):
                self._set_mode_msg(msg, link, addr, now)
        elif t == "PARAM_SET":
            if self.addressed_to_me(msg):
                self._param_set(msg, link, addr)
        elif t == "PARAM_REQUEST_READ":
            if self.addressed_to_me(msg, broadcast_ok=True):
                self._param_read(msg, link, addr)
        elif t == "HEARTBEAT":
            if msg.get_srcSystem() != self.sysid or msg.get_srcComponent() != 1:  # not our own echo
                self.persona.on_heartbeat(msg.get_srcSystem(), now)
        elif t == "PARAM_REQUEST_LIST":
            if self.addressed_to_me(msg, broadcast_ok=True):
                for i, name in enumerate(self.persona.params):
                    self._send_param(name, i, link, addr)
        elif t == "REQUEST_DATA_STREAM":
            if self.addressed_to_me(msg, broadcast_ok=True) and isinstance(self.persona, ArduPilotPersona):
                self._data_stream(msg, link_kind)
        elif t == "MISSION_REQUEST_LIST":
            if self.addressed_to_me(msg, broadcast_ok=True):
                with self.out.only(link, addr, self._faults_of(link)) as mav:
                    mav.mission_count_send(msg.get_srcSystem(), msg.get_srcComponent(), 0,
                                           getattr(msg, "mission_type", 0))
        elif t == "TIMESYNC":
            if msg.tc1 == 0 and isinstance(msg.ts1, int):
                with self.out.only(link, addr, self._faults_of(link)) as mav:
                    mav.timesync_send(self.clock.usec * 1000, msg.ts1)

    def _ack(self, msg: Any, command: int, result: int, link: Link, addr: Addr) -> None:
        with self.out.only(link, addr, self._faults_of(link)) as mav:
            mav.command_ack_send(command, result, 0, 0, msg.get_srcSystem(), msg.get_srcComponent())

    def _command(self, msg: Any, is_int: bool, link: Link, addr: Addr, now: Now) -> None:
        cmd = msg.command
        if is_int:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.x / 1e7, msg.y / 1e7, msg.z)
        else:
            p = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        if any(math.isinf(x) for x in p):
            self.rejected["command_inf_param"] += 1
            self._ack(msg, cmd, DENIED, link, addr)
            return
        if cmd == CMD_REQUEST_MESSAGE:
            result = self._request_message(p[0], link, addr, msg, link_kind=self._kind_of(link))
        elif cmd == CMD_SET_MESSAGE_INTERVAL:
            result = self._set_interval(p[0], p[1], self._kind_of(link))
        elif cmd == CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            self._ack(msg, cmd, ACCEPTED, link, addr)
            self._send_autopilot_version(link, addr)
            return
        elif cmd == CMD_GET_HOME_POSITION:
            self._ack(msg, cmd, ACCEPTED, link, addr)
            with self.out.only(link, addr, self._faults_of(link)):
                self._send(HOME_POSITION)
            return
        elif cmd == CMD_DO_REPOSITION:
            result = self._reposition(msg, is_int, p, now)
        else:
            was_armed = self.v.armed
            result = self.persona.command(cmd, p, now)
            if self.v.armed and not was_armed:
                self._send(HOME_POSITION)  # as ArduPilot and PX4 do at arming
        if result >= 0:  # -1: the request was answered (and acknowledged) already
            self._ack(msg, cmd, result, link, addr)
        self._flush_texts()

    def _faults_of(self, link: Link) -> FaultSpec | None:
        return self.route_faults[self._kind_of(link)]

    def _kind_of(self, link: Link) -> str:
        for k, lk in self.links.items():
            if lk is link:
                return k
        return next(iter(self.links))

    def _reposition(self, msg: Any, is_int: bool, p: tuple[float, ...], now: Now) -> int:
        frame = msg.frame if is_int else FRAME_GLOBAL_RELATIVE_ALT
        lat, lon, alt = p[4], p[5], p[6]
        if not all(math.isfinite(x) for x in (lat, lon, alt)) or frame not in (
                FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT):
            self.rejected["reposition_invalid"] += 1
            return DENIED
        sp = self._global_to_setpoint(lat, lon, alt, frame, None)
        if sp is None:
            return DENIED
        return self.persona.reposition(sp, now)

    def _set_mode_msg(self, msg: Any, link: Link, addr: Addr, now: Now) -> None:
        cm = msg.custom_mode
        if isinstance(self.persona, Px4Persona):
            p = (float(msg.base_mode), float((cm >> 16) & 0xFF), float((cm >> 24) & 0xFF))
        else:
            p = (float(msg.base_mode), float(cm), 0.0)
        result = self.persona.command(176, p + (0.0, 0.0, 0.0, 0.0), now)
        self._ack(msg, 11, result, link, addr)  # as ArduPilot: COMMAND_ACK for SET_MODE (id 11)
        self._flush_texts()

    # -- setpoints ----------------------------------------------------------------------
    def _reject(self, reason: str) -> None:
        self.rejected[reason] += 1

    def _setpoint(self, msg: Any, is_global: bool) -> Setpoint | None:
        """Validate a SET_POSITION_TARGET_* message and convert it to an area-frame setpoint."""
        mask = msg.type_mask
        use_pos = (mask & POS_IGNORE) == 0
        use_vel = (mask & POS_IGNORE) == POS_IGNORE and (mask & VEL_IGNORE) == 0
        if not (use_pos or use_vel):
            self._reject("setpoint_unsupported_type_mask")
            return None
        yaw: float | None = None
        if not (mask & YAW_IGNORE):
            if math.isinf(msg.yaw):
                self._reject("setpoint_non_finite")
                return None
            yaw = None if math.isnan(msg.yaw) else msg.yaw
        vals = (msg.vx, msg.vy, msg.vz) if use_vel else (
            (msg.lat_int, msg.lon_int, msg.alt) if is_global else (msg.x, msg.y, msg.z))
        if not all(math.isfinite(x) for x in vals):
            self._reject("setpoint_non_finite")
            return None
        if use_vel:
            if msg.coordinate_frame not in (FRAME_LOCAL_NED, FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED,
                                            FRAME_BODY_OFFSET_NED, FRAME_GLOBAL, FRAME_GLOBAL_INT,
                                            FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
                self._reject("setpoint_unsupported_frame")
                return None
            vn, ve, vd = vals
            if msg.coordinate_frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
                vn, ve = self._body_to_ned(vn, ve)
            if math.sqrt(vn * vn + ve * ve + vd * vd) > MAX_SPEED_SETPOINT_M_S:
                self._reject("setpoint_absurd")
                return None
            return Setpoint("velocity", ve, vn, -vd, yaw)
        if is_global:
            return self._global_to_setpoint(msg.lat_int / 1e7, msg.lon_int / 1e7, msg.alt,
                                            msg.coordinate_frame, yaw)
        v = self.v
        frame = msg.coordinate_frame
        n, e, d = vals
        if frame == FRAME_LOCAL_NED:  # relative to the EKF origin, not home
            x, y, alt = v.origin_xy[0] + e, v.origin_xy[1] + n, -d
        elif frame == FRAME_LOCAL_OFFSET_NED:
            x, y, alt = v.x + e, v.y + n, v.alt - d
        elif frame in (FRAME_BODY_NED, FRAME_BODY_OFFSET_NED):
            bn, be = self._body_to_ned(n, e)
            x, y, alt = v.x + be, v.y + bn, v.alt - d
        else:
            self._reject("setpoint_unsupported_frame")
            return None
        return self._checked_position(x, y, alt, yaw)

    def _body_to_ned(self, fwd: float, right: float) -> tuple[float, float]:
        c, s = math.cos(self.v.yaw_rad), math.sin(self.v.yaw_rad)
        return c * fwd - s * right, s * fwd + c * right

    def _global_to_setpoint(self, lat: float, lon: float, alt: float, frame: int,
                            yaw: float | None) -> Setpoint | None:
        if not lat_lon_in_range(lat, lon):
            self._reject("setpoint_absurd")
            return None
        if frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT):
            x, y, alt_rel = self.geo.to_area(lat, lon, alt)
        elif frame in (FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
            x, y, _ = self.geo.to_area(lat, lon, 0.0)
            alt_rel = alt
        else:
            self._reject("setpoint_unsupported_frame")
            return None
        return self._checked_position(x, y, alt_rel, yaw)

    def _checked_position(self, x: float, y: float, alt: float, yaw: float | None) -> Setpoint | None:
        lim = self.v.limits
        hx, hy = self.v.home_xy
        if (not all(math.isfinite(c) for c in (x, y, alt)) or math.hypot(x - hx, y - hy) > lim.max_setpoint_dist_m
                or alt > lim.max_alt_m or alt < -0.5):
            self._reject("setpoint_absurd")
            return None
        return Setpoint("position", x, y, max(alt, 0.0), yaw)

    # -- parameters, streams, requests --------------------------------------------------
    def _param_name(self, raw: Any) -> str | None:
        name = raw.decode("ascii", "replace") if isinstance(raw, bytes) else str(raw)
        name = name.rstrip("\x00")
        return name if name in self.persona.params else None

    def _send_param(self, name: str, index: int, link: Link, addr: Addr | None) -> None:
        p = self.persona.params[name]
        with self.out.only(link, addr, self._faults_of(link)) as mav:
            mav.param_value_send(name.encode("ascii"), param_to_wire(p.value, p.mav_type, self.persona.params_bytewise),
                                 p.mav_type, len(self.persona.params), index)

    def _param_read(self, msg: Any, link: Link, addr: Addr) -> None:
        names = list(self.persona.params)
        name = self._param_name(msg.param_id) if msg.param_index == -1 else (
            names[msg.param_index] if 0 <= msg.param_index < len(names) else None)
        if name is None:
            self._reject("param_unknown")
            return
        self._send_param(name, names.index(name), link, addr)

    def _param_set(self, msg: Any, link: Link, addr: Addr) -> None:
        name = self._param_name(msg.param_id)
        if name is None:
            self._reject("param_unknown")
            return
        p = self.persona.params[name]
        if not self.persona.set_param(name, param_from_wire(msg.param_value, p.mav_type, self.persona.params_bytewise)):
            self._reject("param_out_of_range")
        # always answer with the current value: the client sees whether it changed
        self._send_param(name, list(self.persona.params).index(name), link, addr)

    def _set_interval(self, msg_id: float, interval_us: float, link_kind: str) -> int:
        m = int(msg_id) if msg_id == msg_id and 0 <= msg_id < 2 ** 24 else -1
        if m not in STREAMED or m == HEARTBEAT or not math.isfinite(interval_us):
            return UNSUPPORTED if m not in STREAMED else DENIED
        if interval_us == -1:
            self.interval[link_kind][m] = 0
        elif interval_us == 0:
            self.interval[link_kind][m] = self.default_interval.get(m, 0)
        elif 1000 <= interval_us <= 100e6:  # 1 kHz .. 0.01 Hz
            self.interval[link_kind][m] = self.clock.ticks_for(interval_us / 1e6)
        else:
            return DENIED
        self.next_due[link_kind][m] = self.clock.tick
        self._next_any_due = 0
        return ACCEPTED

    def _data_stream(self, msg: Any, link_kind: str) -> None:
        sid, rate, on = msg.req_stream_id, msg.req_message_rate, msg.start_stop
        groups = list(DATA_STREAMS) if sid == 0 else [sid]
        for g in groups:
            for m in DATA_STREAMS.get(g, ()):
                self.interval[link_kind][m] = self.clock.ticks_for(1.0 / rate) if on and 0 < rate <= 100 else 0
                self.next_due[link_kind][m] = self.clock.tick
        self._next_any_due = 0

    def _request_message(self, msg_id: float, link: Link, addr: Addr, msg: Any, link_kind: str) -> int:
        m = int(msg_id) if msg_id == msg_id and 0 <= msg_id < 2 ** 24 else -1
        if m == AUTOPILOT_VERSION:
            self._ack(msg, CMD_REQUEST_MESSAGE, ACCEPTED, link, addr)
            self._send_autopilot_version(link, addr)
            return -1
        if m in STREAMED:
            self._ack(msg, CMD_REQUEST_MESSAGE, ACCEPTED, link, addr)
            with self.out.only(link, addr, self._faults_of(link)):
                self._send(m)
            return -1
        return UNSUPPORTED

    def _send_autopilot_version(self, link: Link, addr: Addr | None) -> None:
        with self.out.only(link, addr, self._faults_of(link)) as mav:
            mav.autopilot_version_send(CAPABILITIES, (1 << 24) | (15 << 16), 0, 0, 0, [0] * 8, [0] * 8, [0] * 8,
                                       0, 0, 0x5A17000 + self.sysid)

    def _flush_texts(self) -> None:
        for sev, text in self.persona.texts:
            self.out.mav.statustext_send(sev, text.encode("ascii", "replace")[:50])
        self.persona.texts.clear()

    # -- telemetry ----------------------------------------------------------------------
    def tick(self, tick: int) -> None:
        """Send every stream that is due at ``tick``; a message due on several links at the
        same tick is packed once and sent on all of them."""
        if self.persona.texts:
            self._flush_texts()
        if tick < self._next_any_due:
            return
        nxt = 1 << 62
        for m in STREAMED:
            routes: list[tuple[Link, FaultSpec | None, Addr | None]] = []
            for kind, link in self.links.items():
                ivl = self.interval[kind].get(m, 0)
                if ivl <= 0:
                    continue
                due = self.next_due[kind]
                if tick >= due[m]:
                    due[m] = tick + ivl
                    routes.append((link, self.route_faults[kind], None))
                nxt = min(nxt, due[m])
            if routes and not (m == HEARTBEAT and self.heartbeat_dead()):
                self.out.override = routes
                try:
                    self._send(m)
                finally:
                    self.out.override = None
        self._next_any_due = nxt

    def heartbeat_dead(self) -> bool:
        return self.heartbeat_killed_at is not None and self.clock.now_s >= self.heartbeat_killed_at

    def geodetic(self) -> tuple[float, float, float]:
        return self.geo.to_geodetic(self.v.x, self.v.y, self.v.alt)

    def _send(self, m: int) -> None:
        v, mav, clock = self.v, self.out.mav, self.clock
        if m == HEARTBEAT:
            p = self.persona
            mav.heartbeat_send(2, p.autopilot_type, p.base_mode(), p.custom_mode(), p.system_status(), 3)
        elif m == SYS_STATUS:
            mav.sys_status_send(SENSORS, SENSORS, SENSORS, 200, 16200, 500, 100, 0, 0, 0, 0, 0, 0)
        elif m == EXTENDED_SYS_STATE:
            mav.extended_sys_state_send(0, int(v.landed_state))
        elif m == LOCAL_POSITION_NED:
            mav.local_position_ned_send(clock.boot_ms, v.y - v.origin_xy[1], v.x - v.origin_xy[0], -v.alt,
                                        v.vy, v.vx, -v.vz)
        elif m == GLOBAL_POSITION_INT:
            lat, lon, amsl = self.geodetic()
            hdg = int(round(math.degrees(v.yaw_rad) * 100)) % 36000
            mav.global_position_int_send(clock.boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                         int(round(amsl * 1000)), int(round(v.alt * 1000)),
                                         _cm(v.vy), _cm(v.vx), _cm(-v.vz), hdg)
        elif m == ATTITUDE:
            mav.attitude_send(clock.boot_ms, 0.0, 0.0, v.yaw_rad, 0.0, 0.0, 0.0)
        elif m == GPS_RAW_INT:
            lat, lon, amsl = self.geodetic()
            speed = math.hypot(v.vx, v.vy)
            cog = int(round(math.degrees(math.atan2(v.vx, v.vy)) * 100)) % 36000 if speed > 0.1 else 65535
            mav.gps_raw_int_send(clock.usec, 3, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                 int(round(amsl * 1000)), 80, 120, int(round(speed * 100)), cog, 12)
        elif m == HOME_POSITION:
            lat, lon, amsl = self.geo.to_geodetic(v.home_xy[0], v.home_xy[1], 0.0)
            # home relative to the EKF origin: PX4 says where; ArduPilot always sends 0
            hn, he = ((v.home_xy[1] - v.origin_xy[1], v.home_xy[0] - v.origin_xy[0])
                      if isinstance(self.persona, Px4Persona) else (0.0, 0.0))
            mav.home_position_send(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(amsl * 1000)),
                                   hn, he, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, clock.usec)
        elif m == GPS_GLOBAL_ORIGIN:
            lat, lon, amsl = self.geo.to_geodetic(v.origin_xy[0], v.origin_xy[1], 0.0)
            mav.gps_global_origin_send(int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(amsl * 1000)),
                                       clock.usec)
        elif m == SYSTEM_TIME:
            mav.system_time_send(int(self.clock.unix_s * 1e6), clock.boot_ms)

    def summary(self) -> dict[str, Any]:
        return {"sysid": self.sysid, "mode": self.persona.mode_name(), "armed": self.v.armed,
                "accepted_setpoints": self.accepted, "rejected": dict(self.rejected)}


def _cm(v_m_s: float) -> int:
    return max(-32768, min(32767, int(round(v_m_s * 100))))


def make_persona(name: str, vehicle: Any, setpoint_timeout_s: float, apm_throttle_low: bool = False) -> Persona:
    if name == "px4":
        return Px4Persona(vehicle, setpoint_timeout_s)
    persona = ArduPilotPersona(vehicle, setpoint_timeout_s)
    persona.throttle_low = apm_throttle_low
    return persona
