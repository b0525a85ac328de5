"""The swarm: peers' positions and the targets they share, with staleness.

What comes over the swarm link (a mesh radio, or the sitl's hub on loopback):

* every other vehicle's ``GLOBAL_POSITION_INT`` under that vehicle's sysid: each companion
  sends its own (:meth:`SwarmLink.send_position`, its component 192; nothing on a real mesh
  sends them otherwise), and the sitl's hub can send them as component 1;
* the ground station's team command (``mav_sat.onboard.start``: COMMAND_INT 31010, episode
  start in UNIX time), acknowledged to the sender;
* the sitl world's older ``EP_START`` / ``EP_END`` (``NAMED_VALUE_INT``, component 191);
* what the other companions send: one ``ADSB_VEHICLE`` per confirmed, currently detected
  track (emitter type UAV; ICAO address ``sysid << 16 | track_id & 0xFFFF``; lat/lon of the
  estimate; horizontal velocity and heading; no altitude: the ranging sensor is 2-D, so
  ``ADSB_FLAGS_VALID_ALTITUDE`` is clear), then a ``NAMED_VALUE_INT "MS_RPT"`` whose value
  ``episode * 1000 + k`` says "my reports for decision k are complete"; just before the marker,
  one ``POSITION_TARGET_GLOBAL_INT`` (time of the decision, lat/lon of the cell, altitude above
  home) with the sender's lattice cell: the position the policies' state gives that vehicle at
  decision k (the simulator's), while its ``GLOBAL_POSITION_INT`` says where it really is (on
  real firmware about one decision behind, and never exactly on the cell). A report is sent
  ``copies`` times back to back (a lossy radio then loses all of it far less often); the
  receiver adds the copies up and keeps, for each marker, only the parts that came with it
  (within ``REPORT_BURST_WALL_S``): parts whose own marker was lost do not join the next
  decision's report.
* the point each companion is flying to (its setpoint as sent to its autopilot, after the
  separation guard: ``mav_sat.onboard.controller.separation``): a ``POSITION_TARGET_GLOBAL_INT``
  whose ``type_mask`` is ``POSITION_VELOCITY_MASK`` (position and the vehicle's velocity; the
  cell above is position only), sent when it changes and at least every 0.2 s.

:class:`PeerTable` is the logic (no sockets; unit-tested): it stamps everything with the
receiver's own autopilot time on arrival (peers' clocks are not trusted), so a sped-up sitl
and a real swarm age entries the same way. Peers silent for ``stale_s`` drop out of the
features; pending reports older than ``stale_s`` are forgotten. :class:`SwarmLink` is the
pymavlink socket, validating every message where it enters and counting what it drops.

Imports: numpy, pymavlink (inside :class:`SwarmLink`), ``mav_sat.onboard.frames``.
"""

from __future__ import annotations

import logging
import math
import select
import time
from collections import Counter
from collections.abc import Set as AbstractSet
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mav_sat.onboard.frames import AreaPlacement
from mav_sat.onboard.link.pymavlink_link import (
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    POSITION_ONLY_MASK,
    POSITION_VELOCITY_MASK,
    mavlink2_connection,
    read_messages,
)
from mav_sat.onboard.link.validate import WORLD_COMPONENT_ID
from mav_sat.onboard.start import TeamCommand, ack_team_command, parse_team_command

log = logging.getLogger(__name__)

REPORT_NAME = "MS_RPT"
ADSB_EMITTER_TYPE_UAV = 14
ADSB_ALTITUDE_TYPE_GEOMETRIC = 1
ADSB_FLAGS_VALID_COORDS = 1
ADSB_FLAGS_VALID_HEADING = 4
ADSB_FLAGS_VALID_VELOCITY = 8
ADSB_FLAGS_VALID_CALLSIGN = 16
ADSB_FLAGS_SIMULATED = 64
#: Components a peer's GLOBAL_POSITION_INT may come from: its autopilot (forwarded, or the
#: sitl's hub) or its companion (MAV_COMP_ID_ONBOARD_COMPUTER2).
POSITION_COMPONENTS = (1, 192)
#: A report's parts (its tracks and its cell) go out back to back with its marker, so they
#: arrive together; parts that came more than this long (wall s) before a marker are what is
#: left of an earlier report whose marker was lost, not parts of this one.
REPORT_BURST_WALL_S = 0.15


def icao_address(sysid: int, track_id: int) -> int:
    """24-bit ICAO address of a shared track: ``sysid << 16 | (track_id & 0xFFFF)``."""
    return ((int(sysid) & 0xFF) << 16) | (int(track_id) & 0xFFFF)


def report_key(episode: int, k: int) -> int:
    """The MS_RPT value of decision ``k`` of ``episode``."""
    return int(episode) * 1000 + int(k)


@dataclass
class Peer:
    """One other vehicle as seen over the swarm link.

    Attributes:
        sysid: its MAVLink system id.
        pos_area: last reported ``(x_m, y_m, alt_m)``, area frame.
        pos_time_s: own autopilot time when it came (s).
        report_time_s: own autopilot time of its last MS_RPT marker (s), or None.
        report_key: the decision key of that marker.
        report_wall_s: wall time (``time.monotonic()``) that marker came, or None.
        pending: ``(icao, x_m, y_m, time_s, wall_s)`` reports since its last marker.
        reports: marker key -> ICAO address -> the ``(x_m, y_m)`` it reported for that decision.
        pending_cell: the lattice cell ``(x_m, y_m, wall_s)`` sent since its last marker, or None.
        cells: marker key -> its lattice cell at that decision.
        setpoint: the point it last said it flies to ``(x_m, y_m)``, or None.
        setpoint_time_s: own autopilot time when that came (s).
    """

    sysid: int
    pos_area: tuple[float, float, float] | None = None
    pos_time_s: float = -math.inf
    report_time_s: float | None = None
    report_key: int | None = None
    report_wall_s: float | None = None
    pending: list[tuple[int, float, float, float, float]] = field(default_factory=list)
    reports: dict[int, dict[int, tuple[float, float]]] = field(default_factory=dict)
    pending_cell: tuple[float, float, float] | None = None
    cells: dict[int, tuple[float, float]] = field(default_factory=dict)
    setpoint: tuple[float, float] | None = None
    setpoint_time_s: float = -math.inf


class PeerTable:
    """Peers' positions and target reports, aged by the receiver's autopilot clock.

    Args:
        own_sysid: this vehicle's sysid (its own traffic is not a peer's).
        n_agents: team size; sysids ``1..n_agents`` are the team.
        stale_s: a peer position or report older than this (own autopilot s) is ignored.
    """

    def __init__(self, own_sysid: int, n_agents: int, stale_s: float = 2.0) -> None:
        if not (1 <= own_sysid <= n_agents):
            raise ValueError(f"own sysid {own_sysid} is not in the team 1..{n_agents}")
        if not (math.isfinite(stale_s) and stale_s > 0):
            raise ValueError(f"stale_s must be > 0, got {stale_s!r}")
        self.own_sysid = own_sysid
        self.n_agents = n_agents
        self.stale_s = stale_s
        self.peers: dict[int, Peer] = {s: Peer(s) for s in range(1, n_agents + 1) if s != own_sysid}

    def is_peer(self, sysid: int) -> bool:
        return sysid in self.peers

    def update_position(self, sysid: int, pos_area: tuple[float, float, float], now_s: float) -> bool:
        p = self.peers.get(sysid)
        if p is None or not all(math.isfinite(v) for v in pos_area):
            return False
        p.pos_area = (float(pos_area[0]), float(pos_area[1]), float(pos_area[2]))
        p.pos_time_s = now_s
        return True

    def update_setpoint(self, sysid: int, x_m: float, y_m: float, now_s: float) -> bool:
        """Peer ``sysid`` flies to ``(x_m, y_m)`` (area frame), said at own autopilot time ``now_s``."""
        p = self.peers.get(sysid)
        if p is None or not (math.isfinite(x_m) and math.isfinite(y_m)):
            return False
        p.setpoint = (float(x_m), float(y_m))
        p.setpoint_time_s = now_s
        return True

    def add_report(self, sysid: int, icao: int, x_m: float, y_m: float, now_s: float,
                   wall_s: float | None = None) -> bool:
        """One track of peer ``sysid`` (ICAO address ``icao``) for the report its next marker
        closes; ``wall_s``: wall-clock arrival (default: now)."""
        p = self.peers.get(sysid)
        if p is None or not (math.isfinite(x_m) and math.isfinite(y_m)) or (icao >> 16) != sysid:
            return False
        now_wall_s = time.monotonic() if wall_s is None else wall_s
        p.pending.append((icao, float(x_m), float(y_m), now_s, now_wall_s))
        return True

    def add_cell(self, sysid: int, x_m: float, y_m: float, wall_s: float | None = None) -> bool:
        """Peer ``sysid``'s lattice cell for the decision its next marker closes."""
        p = self.peers.get(sysid)
        if p is None or not (math.isfinite(x_m) and math.isfinite(y_m)):
            return False
        p.pending_cell = (float(x_m), float(y_m), time.monotonic() if wall_s is None else wall_s)
        return True

    def mark(self, sysid: int, key: int, now_s: float, wall_s: float | None = None) -> bool:
        """Peer ``sysid`` finished its reports (and its cell) for decision ``key``: the parts
        that came with this marker join that decision's report (a later copy of the same
        report adds to it; a track in both keeps its latest point)."""
        p = self.peers.get(sysid)
        if p is None:
            return False
        now_wall_s = time.monotonic() if wall_s is None else wall_s
        parts = {icao: (x, y) for icao, x, y, t, w in p.pending
                 if now_s - t <= self.stale_s and now_wall_s - w <= REPORT_BURST_WALL_S}
        new = key not in p.reports
        p.reports.setdefault(key, {}).update(parts)
        p.pending.clear()
        if p.pending_cell is not None:
            if now_wall_s - p.pending_cell[2] <= REPORT_BURST_WALL_S:
                p.cells[key] = p.pending_cell[:2]
            p.pending_cell = None
        if new and (p.report_key is None or key > p.report_key):  # not a late copy of an old one
            p.report_time_s = now_s
            p.report_key = key
            p.report_wall_s = now_wall_s
        for old in [k for k in p.reports if k < key - 5]:
            del p.reports[old]
        for old in [k for k in p.cells if k < key - 5]:
            del p.cells[old]
        return True

    # -- queries ---------------------------------------------------------------------------
    def fresh_positions(self, now_s: float) -> dict[int, tuple[float, float, float]]:
        """Positions of peers heard within ``stale_s`` (sysid -> area frame point)."""
        return {s: p.pos_area for s, p in self.peers.items()
                if p.pos_area is not None and now_s - p.pos_time_s <= self.stale_s}

    def fresh_plans(self, now_s: float) -> dict[int, tuple[tuple[float, float], tuple[float, float] | None]]:
        """Each fresh peer's ``(position (x_m, y_m), setpoint (x_m, y_m) or None)``, area frame,
        by agent index (sysid - 1); a setpoint older than ``stale_s`` counts as none."""
        out = {}
        for s, p in self.peers.items():
            if p.pos_area is None or now_s - p.pos_time_s > self.stale_s:
                continue
            sp = p.setpoint if now_s - p.setpoint_time_s <= self.stale_s else None
            out[s - 1] = ((p.pos_area[0], p.pos_area[1]), sp)
        return out

    def state_positions(self, key: int, now_s: float, missing_at: tuple[float, float] | None = None,
                        ) -> dict[int, tuple[float, float]]:
        """Each fresh peer's position for the policy's state at decision ``key`` (sysid ->
        area ``(x_m, y_m)``): the lattice cell it sent with its report of ``key`` where that
        came, else ``missing_at`` if given (the start cell at an episode's first decision,
        where every vehicle is by the start's rules), else where it is (``fresh_positions``)."""
        out = {s: (p[0], p[1]) for s, p in self.fresh_positions(now_s).items()}
        for s, p in self.peers.items():
            if s not in out:
                continue
            if key in p.cells:
                out[s] = p.cells[key]
            elif missing_at is not None:
                out[s] = missing_at
        return out

    def reporting_peers(self, now_s: float) -> set[int]:
        """Peers whose controllers sent a marker within ``3 * stale_s``: those a decision
        waits for (a dead companion stops being waited for)."""
        return {s for s, p in self.peers.items()
                if p.report_time_s is not None and now_s - p.report_time_s <= 3 * self.stale_s}

    def reports_complete(self, key: int, now_s: float, skip: AbstractSet[int] = frozenset()) -> bool:
        """Every reporting peer (except those in ``skip``) has reported for ``key``."""
        return all(key in self.peers[s].reports for s in self.reporting_peers(now_s) - skip)

    def reports(self, key: int, fallback: bool = True) -> tuple[list[tuple[float, float]], int]:
        """Every peer's points for decision ``key`` (area frame), and how many peers' came
        from the previous decision instead (``fallback``: a peer whose report for ``key`` is
        not in yet contributes its report for ``key - 1``)."""
        out: list[tuple[float, float]] = []
        stale = 0
        for p in self.peers.values():
            pts = p.reports.get(key)
            if pts is None and fallback:
                pts = p.reports.get(key - 1)
                stale += pts is not None
            out.extend((pts or {}).values())
        return out, stale

    def forget_reports(self) -> None:
        for p in self.peers.values():
            p.pending.clear()
            p.reports.clear()
            p.pending_cell = None
            p.cells.clear()


def merge_points(points: list[tuple[float, float]], radius_m: float = 2.0) -> np.ndarray:
    """Greedy merge of points closer than ``radius_m`` (first point of a cluster keeps its
    place, later ones average in). Returns ``(K, 2)`` float64."""
    clusters: list[list[float]] = []  # [sum_x, sum_y, n]
    r2 = radius_m * radius_m
    for x, y in points:
        for c in clusters:
            cx, cy = c[0] / c[2], c[1] / c[2]
            if (cx - x) ** 2 + (cy - y) ** 2 < r2:
                c[0] += x
                c[1] += y
                c[2] += 1
                break
        else:
            clusters.append([x, y, 1.0])
    if not clusters:
        return np.zeros((0, 2))
    return np.array([[c[0] / c[2], c[1] / c[2]] for c in clusters], dtype=np.float64)


class SwarmLink:
    """The companion's swarm socket (pymavlink), feeding a :class:`PeerTable`.

    Args:
        url: pymavlink connection string (``udpin:127.0.0.1:14700+i``).
        own_sysid: our sysid (messages go out as ``own_sysid`` / ``compid``).
        table: the peer table to update.
        placement: area placement for geodetic <-> area conversions.
        signing_key: sign all sent, accept only correctly signed.
    """

    def __init__(self, url: str, own_sysid: int, table: PeerTable, placement: AreaPlacement,
                 signing_key: bytes | None = None, compid: int = 192) -> None:

        self.url = url
        self.table = table
        self.placement = placement
        self.own_sysid = own_sysid
        try:
            self.conn = mavlink2_connection(url, own_sysid, compid, signing_key)
        except Exception as exc:  # noqa: BLE001 - bad URL or busy port
            raise ValueError(f"cannot open swarm link {url!r}: {exc}") from exc
        self.received: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self.sent: Counter[str] = Counter()
        self.announcements: list[tuple[str, int, float]] = []
        #: Team commands received since the last :meth:`take_commands`, in arrival order.
        self.commands: list[TeamCommand] = []
        self.last_rx_wall_s: float | None = None

    def close(self) -> None:
        self.conn.close()

    def poll(self, now_s: float, timeout_s: float = 0.0) -> list[tuple[str, int, float]]:
        """Read what arrived; returns the world's announcements ``(name, value, time_s)``."""
        out: list[tuple[str, int, float]] = []
        if timeout_s > 0:
            try:
                select.select([self.conn.fd], [], [], timeout_s)
            except (OSError, ValueError):
                pass
        def handle(msg: Any) -> str:
            why = self._handle(msg, now_s, out)
            if not why:
                self.received[msg.get_type()] += 1
                self.last_rx_wall_s = time.monotonic()
            return why

        read_messages(self.conn, handle, self.dropped, url=self.url)
        return out

    def take_commands(self) -> list[TeamCommand]:
        """The team commands received since the last call (each copy; the caller dedupes)."""
        out, self.commands = self.commands, []
        return out

    def _handle(self, msg: Any, now_s: float, out: list[tuple[str, int, float]]) -> str:
        t = msg.get_type()
        if t == "BAD_DATA":
            return "bad_data"
        sysid, comp = msg.get_srcSystem(), msg.get_srcComponent()
        if t == "COMMAND_INT":
            cmd = parse_team_command(msg, self.own_sysid)
            if isinstance(cmd, str):
                return cmd
            self.commands.append(cmd)
            ack_team_command(self.conn.mav, cmd, accepted=True)
            self.sent["COMMAND_ACK"] += 1
            return ""
        if t == "NAMED_VALUE_INT":
            name = msg.name.decode("ascii", "replace") if isinstance(msg.name, bytes) else str(msg.name)
            name = name.rstrip("\x00")
            if comp == WORLD_COMPONENT_ID and sysid == self.own_sysid:
                out.append((name, int(msg.value), msg.time_boot_ms / 1000.0))
                return ""
            if name == REPORT_NAME and self.table.is_peer(sysid):
                self.table.mark(sysid, int(msg.value), now_s, time.monotonic())
                return ""
            return "unexpected_named_value"
        if not self.table.is_peer(sysid):
            return "wrong_sysid"
        if t == "GLOBAL_POSITION_INT":
            if comp not in POSITION_COMPONENTS:
                return "wrong_compid"
            xy = self._area_point(msg.lat, msg.lon)
            if xy is None:
                return "absurd"
            alt = msg.relative_alt / 1000.0
            if not self.table.update_position(sysid, (xy[0], xy[1], alt), now_s):
                return "non_finite"
            return ""
        if t == "POSITION_TARGET_GLOBAL_INT":
            if comp not in POSITION_COMPONENTS:
                return "wrong_compid"
            xy = self._area_point(msg.lat_int, msg.lon_int)
            if xy is None:
                return "absurd"
            if msg.type_mask == POSITION_VELOCITY_MASK:  # the point it flies to, not its cell
                return "" if self.table.update_setpoint(sysid, *xy, now_s) else "non_finite"
            if not self.table.add_cell(sysid, *xy, time.monotonic()):
                return "non_finite"
            return ""
        if t == "ADSB_VEHICLE":
            if msg.emitter_type != ADSB_EMITTER_TYPE_UAV or not (msg.flags & ADSB_FLAGS_VALID_COORDS):
                return "adsb_not_a_track"
            xy = self._area_point(msg.lat, msg.lon)
            if xy is None:
                return "absurd"
            if not self.table.add_report(sysid, int(msg.ICAO_address), *xy, now_s, time.monotonic()):
                return "bad_report"
            return ""
        return "ignored_type"

    def _area_point(self, lat_e7: int, lon_e7: int) -> tuple[float, float] | None:
        """A message's lat/lon (degE7) in the area frame, or None when out of range."""
        if not (-90e7 <= lat_e7 <= 90e7 and -180e7 <= lon_e7 <= 180e7):
            return None
        x, y, _ = self.placement.geodetic_to_area(lat_e7 / 1e7, lon_e7 / 1e7, 0.0)
        return float(x), float(y)

    # -- sending ---------------------------------------------------------------------------
    def send_position(self, lat_deg: float, lon_deg: float, amsl_m: float, rel_alt_m: float,
                      vel_ned_m_s: tuple[float, float, float], time_ms: int, yaw_rad: float | None) -> None:
        """Our own position for the peers: one GLOBAL_POSITION_INT (altitude above home)."""
        vn, ve, vd = (max(-327.0, min(327.0, v)) for v in vel_ned_m_s)
        hdg = 65535 if yaw_rad is None else int(round(math.degrees(yaw_rad) % 360.0 * 100)) % 36000
        self.conn.mav.global_position_int_send(
            int(time_ms) & 0xFFFFFFFF, int(round(lat_deg * 1e7)), int(round(lon_deg * 1e7)),
            int(round(amsl_m * 1000)), int(round(rel_alt_m * 1000)),
            int(round(vn * 100)), int(round(ve * 100)), int(round(vd * 100)), hdg)
        self.sent["GLOBAL_POSITION_INT"] += 1

    def send_setpoint(self, x_m: float, y_m: float, rel_alt_m: float, vel_ned_m_s: tuple[float, float, float],
                      time_ms: int) -> None:
        """The point we fly to (area frame; altitude above home) for the peers' separation
        guards: one POSITION_TARGET_GLOBAL_INT with position and our velocity."""
        lat, lon, _ = self.placement.area_to_geodetic(x_m, y_m, 0.0)
        vn, ve, vd = (max(-100.0, min(100.0, float(v))) for v in vel_ned_m_s)
        self.conn.mav.position_target_global_int_send(
            int(time_ms) & 0xFFFFFFFF, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_VELOCITY_MASK,
            int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), float(rel_alt_m),
            vn, ve, vd, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.sent["POSITION_TARGET_GLOBAL_INT"] += 1

    def send_reports(self, tracks: list[tuple[int, float, float, float, float]], key: int,
                     time_ms: int, cell: tuple[float, float, float] | None = None, copies: int = 1) -> None:
        """One ADSB_VEHICLE per ``(track_id, x_m, y_m, vx_m_s, vy_m_s)``, our lattice ``cell``
        ``(x_m, y_m, altitude above home m)`` if given, then the marker; all of it ``copies``
        times (built once, packed again for each copy: each has its own sequence number)."""
        msgs = self._report_messages(tracks, key, time_ms, cell)
        for _ in range(max(1, int(copies))):
            for m in msgs:
                self.conn.mav.send(m)
                self.sent[m.get_type()] += 1

    def _report_messages(self, tracks: list[tuple[int, float, float, float, float]], key: int,
                         time_ms: int, cell: tuple[float, float, float] | None) -> list[Any]:
        mav = self.conn.mav
        out = []
        for tid, x, y, vx, vy in tracks:
            lat, lon, _ = self.placement.area_to_geodetic(x, y, 0.0)
            speed = math.hypot(vx, vy)
            heading = (math.degrees(math.atan2(vx, vy)) % 360.0) if speed > 0.05 else 0.0
            flags = ADSB_FLAGS_VALID_COORDS | ADSB_FLAGS_VALID_CALLSIGN | ADSB_FLAGS_SIMULATED
            if speed > 0.05:
                flags |= ADSB_FLAGS_VALID_HEADING | ADSB_FLAGS_VALID_VELOCITY
            callsign = f"T{self.own_sysid:02d}{tid & 0xFFFF:04X}"[:8].encode("ascii")
            out.append(mav.adsb_vehicle_encode(
                icao_address(self.own_sysid, tid), int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                ADSB_ALTITUDE_TYPE_GEOMETRIC, 0, int(round(heading * 100)) % 36000,
                min(65535, int(round(speed * 100))), 0, callsign, ADSB_EMITTER_TYPE_UAV, 0, flags, 0))
        if cell is not None:
            lat, lon, _ = self.placement.area_to_geodetic(cell[0], cell[1], 0.0)
            out.append(mav.position_target_global_int_encode(
                int(time_ms) & 0xFFFFFFFF, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POSITION_ONLY_MASK,
                int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), float(cell[2]),
                0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        out.append(mav.named_value_int_encode(int(time_ms) & 0xFFFFFFFF, REPORT_NAME.encode("ascii"), int(key)))
        return out
