"""``ControllerConfig``: every number and switch of the onboard controller, documented once.

Used three ways: built in tests, read from a TOML file (``mav-sat fly --config
companion.toml``; keys are the field names, at the top level or in a ``[controller]``
table), and overridden by ``mav-sat fly`` flags generated from this docstring
(``mav_sat._util.cli_options.add_dataclass_options``), so help text and defaults cannot drift.

Imports: the standard library only (``tomllib``, or ``tomli`` on Python 3.10).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

from mav_sat._util.validate import requirement
from mav_sat.onboard.controller.failsafe import FAILSAFES, RECOVERIES, FailsafeAction, Recovery
from mav_sat.onboard.frames import GeodeticOrigin
from mav_sat.onboard.link.validate import connection_for, parse_connection

log = logging.getLogger(__name__)

__all__ = ["ControllerConfig", "load_toml", "parse_area_origin", "FAILSAFES", "RECOVERIES", "Backend",
           "Flavour", "RangingClock", "StartMode"]

#: When episodes start: on the ground station's team command, or at once (a lone vehicle).
StartMode = Literal["team", "now"]
#: The autopilot's flavour; "" takes it from the HEARTBEAT.
Flavour = Literal["", "px4", "ardupilot"]
#: The MAVLink library of the autopilot link (the names :func:`mav_sat.onboard.link.open_link` takes).
Backend = Literal["pymavlink", "mavsdk"]
#: What a ranging scan's boot-clock time_usec counts from.
RangingClock = Literal["autopilot", "sensor"]
STARTS: tuple[StartMode, ...] = get_args(StartMode)
FLAVOURS: tuple[Flavour, ...] = get_args(Flavour)
BACKENDS: tuple[Backend, ...] = get_args(Backend)
RANGING_CLOCKS: tuple[RangingClock, ...] = get_args(RangingClock)
#: Ground altitudes (m AMSL) an area origin may have: the Dead Sea shore to the highest airfields.
ORIGIN_ALT_MIN_M = -450.0
ORIGIN_ALT_MAX_M = 6000.0
#: Settings renamed since: old key -> new field. A TOML file may still use the old key (a
#: DeprecationWarning says so); the command line knows only the new name.
RENAMED = {"altitude": "altitude_m"}


@dataclass(frozen=True)
class ControllerConfig:
    """Configuration of one companion computer's controller (times in the autopilot's clock
    unless the name says wall).

    Attributes:
        policy: Policy file (.npz) to fly.
        agent: This vehicle's index K in the team, from 0 (its sysid K+1 on the swarm link).
        autopilot_sysid: The autopilot's MAVLink system id: 0 for K+1 (the multi-vehicle
            convention; PX4 MAV_SYS_ID / ArduPilot SYSID_THISMAV default to 1, so vehicles 2..
            need it set there, see docs/deploy.md), -1 for the first autopilot heard on the
            link, or the id itself.
        autopilot: Connection string of the autopilot link, in pymavlink form (udpin:HOST:PORT,
            udpout:, udp:, tcp:, tcpin:, /dev/DEVICE,BAUD) or as a mavsdk URL (udpin://HOST:PORT,
            udpout://, udp://, tcp://, tcpin://, tcpout://, serial:///dev/DEVICE:BAUD), either for
            either backend; empty for udpin:127.0.0.1:(offboard_port_base+K).
        swarm: Connection string of the swarm link (pymavlink form or mavsdk URL, as for the
            autopilot link); empty for
            udpin:127.0.0.1:(swarm_port_base+K); none for no swarm (peers unknown).
        ranging: Connection string of the ranging sensor's link (pymavlink form or mavsdk URL, as
            for the autopilot link); empty
            for the autopilot link; none to fly search-only (no detections).
        ranging_clock: What a ranging scan's boot-clock time_usec counts from: autopilot (the
            autopilot's boot clock: a sensor forwarded by the autopilot, or the sitl's world) or
            sensor (the sensor's own power-up: mapped onto the autopilot's clock by the smallest
            arrival - stamp of the last 100 scans). A UNIX time_usec (2001 or later) is always
            mapped through the autopilot's SYSTEM_TIME / TIMESYNC. On a separate ranging link
            as on the autopilot link, the pose and yaw (BODY_FRD scans) are the autopilot's at
            the scan's time.
        backend: MAVLink library of the autopilot link.
        flavour: Autopilot flavour; empty (the default) to take it from the HEARTBEAT.
        area_origin: Geodetic position "LAT,LON,ALT" (deg, deg, m AMSL) of the area corner
            (0, 0); on the command line three numbers LAT LON ALT (negative ones too) or
            --area-origin=LAT,LON,ALT. Empty places the area so that the vehicle's home is the
            scenario's agent start (a lone vehicle only: real homes are metres apart, so a
            team with a swarm link needs it).
        start: When episodes start: team (on the ground station's team command over the swarm
            link, mav-sat start) or now (a lone vehicle: one episode as soon as it is at the
            start cell).
        arm: The operator's go (a bench, a SITL, a lone vehicle): arm a disarmed vehicle on the
            ground and take off. Without it the controller connects, places the area and waits
            for an arm order in the ground station's team command (mav-sat start --arm); it never
            arms because it was started. An airborne vehicle is never armed or taken, go or not:
            it is continued only in PX4 OFFBOARD / ArduPilot GUIDED, which the operator selects.
        altitude_m: Flight altitude above home of agent 0 (m); agent K flies at altitude_m +
            K * alt_layer_m.
        alt_layer_m: Height between the agents' altitude layers (m): no two agents share one.
        min_peer_distance_m: A new cell closer than this (3-D, m) to a peer's last known
            position is not flown; the vehicle stays where it is for that decision.
        horizontal_separation_m: Horizontal minimum distance between any two vehicles of the
            team (m), whatever their layers; 0 turns it off. The team waits at the start cell
            in slots 0.5 m farther apart (agent K of N at bearing 360 K / N deg from x on a circle
            of radius (sep + 0.5) / (2 sin(180 / N deg)); the sitl world's
            --horizontal-separation-m must match), and every setpoint passes a guard: agent K
            keeps this far from where agents 0..K-1 are and fly to (and from their ways there),
            flies into no peer, and goes round them on the shortest way inside the fence
            (deflections counted in the summary). The policy's cells stay the
            paper's, where agents may share one.
        alt_min_m: Lowest altitude the geofence allows (m).
        alt_max_m: Highest altitude the geofence allows (m).
        fence_margin_m: Keep-out distance from the area's sides (m): a lattice cell closer to a
            side than this is flown this far inside it (the policy's cell stays the paper's, boundary
            cells included), so the autopilot's overshoot stays inside the area. The default is
            above the overshoot of a full-speed (3 m/s) stop on PX4 SIH and ArduCopter SITL
            (docs/deploy.md, section 5, has the measurements).
        steps: Stop after this many decisions in all (0: fly until the sitl says all done or
            a signal comes).
        signing_key: MAVLink 2 signing key file (32 raw bytes or 64 hex digits); empty: no
            signing.
        accept_unsigned: With a signing key, still accept unsigned frames from the autopilot
            (one that does not sign, e.g. PX4 before v1.18); off: unsigned frames are dropped.
        setpoint_period_s: Re-send the current setpoint at least this often in autopilot time
            (s); setpoint_wall_period_s bounds it in wall-clock time too.
        setpoint_wall_period_s: Re-send the current setpoint at least this often in wall-clock
            time (s), whatever the autopilot's clock does (setpoint_period_s: in its time).
        setpoint_sender: Re-send the current setpoint every setpoint_wall_period_s from a thread of its own
            (pymavlink backend), so a slow decision, log write or recording never stops the
            stream; off: only the loop re-sends it (as before; for comparison).
        scan_wait_s: A decision waits at most this long after its time for the ranging scan
            of that time (s); the scan comes with the position of that time, so one missing
            by then was lost and the previous scan stands in.
        report_wait_s: A decision waits at most this long after its time for the peers'
            reports of that time (s); a peer whose report is not in by then counts with its
            report of the previous decision.
        report_wait_wall_s: A decision waits for missing peers' reports at least this long in
            wall time as well (s), counted from when this controller first looked at the
            decision: a sped-up sitl turns a report's few wall milliseconds on its way into
            autopilot time (at x5, 0.1 s of report_wait_s is 20 ms, which two loaded cores
            miss), so a peer would count as slow and its previous report would stand in; at
            speed 1 the autopilot-time wait is the longer one.
        report_copies: Send each decision's report (tracks, cell, marker) this many times back
            to back, so that one lost datagram seldom loses a peer's report (docs/deploy.md,
            section 5, works out the odds over a lossy link).
        arrival_tol_m: The vehicle has arrived at its cell when within this distance (m).
        resnap_dist_m: Farther than this from its cell at a decision, the vehicle's lattice
            cell is re-taken as the nearest lattice point of where it is (m): after a hold, a
            failsafe or a restart, not while it is on its way: real firmware runs about one
            decision behind its cell, so the default lies between the largest arrival errors
            flown (docs/deploy.md, section 5) and two 3 m moves (6 m).
        merge_radius_m: Known targets closer than this are one target (m).
        detect_tentative: Count a not yet confirmed track that has a return in the latest scan
            as detected, as the simulator detects a target the moment it is in range (the
            M-of-N confirmation would lag a few scans); turn off with a cluttered sensor.
        peer_stale_s: A peer (or its report) not heard for this long is ignored (s).
        heartbeat_timeout_s: The autopilot is lost when no HEARTBEAT came for this long in
            autopilot time (or, when nothing at all comes, in wall time) (s), and for at least
            heartbeat_timeout_wall_s in wall-clock time.
        heartbeat_timeout_wall_s: The autopilot counts as lost only once no HEARTBEAT came for
            at least this long in wall-clock time too (s), so a sped-up simulation and packet
            loss do not trip heartbeat_timeout_s alone.
        failsafe: What to command after holding: rtl (return to launch) or land.
        failsafe_delay_s: Hold this long (autopilot or wall time, whichever comes first) before
            the failsafe (s).
        on_recovery: When the autopilot comes back after a failsafe: resume (fly on once the
            vehicle, still armed and airborne, is in OFFBOARD / GUIDED: the operator switches it
            back from the failsafe's mode, which is never overridden; never re-arm) or stay
            (leave the vehicle to its failsafe and exit).
        takeoff_timeout_s: Wait at most this long (wall s) to reach the flight altitude.
        arm_retry_s: While the autopilot refuses to arm (PX4 for a few seconds after boot and
            after a landing, ArduPilot while a pre-arm check fails), ask again every 1.5 s for
            at most this long (wall s); 0 gives up at the first refusal.
        max_home_distance_m: Refuse to arm when home is farther than this (m) from the search
            area (from home to the area's nearest point; 0 inside it). The default is a few
            hundred metres: beyond the line of sight a pilot keeps to a small multirotor, and
            well below what a digit of the area origin's latitude or longitude mistyped
            moves it (0.01 deg, about 1.1 km of latitude).
        set_failsafe_params: Before arming, set the autopilot parameters the pre-flight checks
            need instead of refusing (the autopilot's own failsafe for a lost companion, and
            its RTL altitude at this agent's layer; docs/deploy.md lists them). Off: read and
            refuse, naming the values to set.
        return_speed_m_s: The slowest ground speed expected on the way home (m/s): the return
            may take distance / this + 30 s before the controller lands where it is.
        connect_timeout_s: Wait at most this long (wall s) for the first HEARTBEAT.
        healthy_timeout_s: Wait at most this long (wall s) for telemetry and home.
        offboard_port_base: Port base of default autopilot URLs (PX4 convention 14540).
        swarm_port_base: Port base of default swarm URLs.
        vehicles: The policy's team must have this many agents (0: any).
        targets: The policy's scenario must have this many targets (0: any).
        actions: Comma-separated action names the controller may fly; empty for the paper's
            lattice moves (stay, +x1, +x3, +y1, +y3, -x1, -x3, -y1, -y3).
        json: End with a JSON summary of the flight on stdout.
    """

    policy: str = ""
    agent: int = 0
    autopilot: str = ""
    swarm: str = ""
    ranging: str = ""
    ranging_clock: RangingClock = "autopilot"
    backend: Backend = "pymavlink"
    flavour: Flavour = ""
    area_origin: str = ""
    autopilot_sysid: int = 0
    start: StartMode = "team"
    arm: bool = False
    altitude_m: float = 10.0
    alt_layer_m: float = 2.0
    min_peer_distance_m: float = 1.5
    horizontal_separation_m: float = 1.5
    alt_min_m: float = 2.0
    alt_max_m: float = 30.0
    fence_margin_m: float = 2.0
    steps: int = 0
    signing_key: str = ""
    accept_unsigned: bool = False
    setpoint_period_s: float = 0.1
    setpoint_wall_period_s: float = 0.1
    setpoint_sender: bool = True
    scan_wait_s: float = 0.04
    report_wait_s: float = 0.1
    report_wait_wall_s: float = 0.05
    report_copies: int = 3
    arrival_tol_m: float = 0.5
    resnap_dist_m: float = 6.0
    merge_radius_m: float = 2.0
    detect_tentative: bool = True
    peer_stale_s: float = 2.0
    heartbeat_timeout_s: float = 8.0
    heartbeat_timeout_wall_s: float = 1.0
    failsafe: FailsafeAction = "rtl"
    failsafe_delay_s: float = 3.0
    on_recovery: Recovery = "stay"
    takeoff_timeout_s: float = 60.0
    arm_retry_s: float = 30.0
    max_home_distance_m: float = 300.0
    set_failsafe_params: bool = False
    return_speed_m_s: float = 1.0
    connect_timeout_s: float = 30.0
    healthy_timeout_s: float = 60.0
    offboard_port_base: int = 14540
    swarm_port_base: int = 14700
    vehicles: int = 0
    targets: int = 0
    actions: str = ""
    json: bool = False

    def __post_init__(self) -> None:
        need = requirement("invalid controller configuration")
        self._check_choices(need)
        self._check_numbers(need)
        self._check_links(need)

    def _check_choices(self, need: Callable[[bool, str], None]) -> None:
        """The agent index, the choice fields, the report copies and the autopilot's sysid."""
        need(isinstance(self.agent, int) and 0 <= self.agent <= 254,
             f"agent must be an integer in 0..254, got {self.agent!r}")
        need(self.backend in BACKENDS, f"backend must be pymavlink or mavsdk, got {self.backend!r}")
        need(self.flavour in FLAVOURS, f"flavour must be px4, ardupilot or empty, got {self.flavour!r}")
        need(self.failsafe in FAILSAFES, f"failsafe must be one of {FAILSAFES}, got {self.failsafe!r}")
        need(self.on_recovery in RECOVERIES, f"on_recovery must be one of {RECOVERIES}, got {self.on_recovery!r}")
        need(self.ranging_clock in RANGING_CLOCKS,
             f"ranging_clock must be autopilot or sensor, got {self.ranging_clock!r}")
        need(self.start in STARTS, f"start must be one of {STARTS}, got {self.start!r}")
        need(isinstance(self.report_copies, int) and not isinstance(self.report_copies, bool)
             and 1 <= self.report_copies <= 10,
             f"report_copies must be an integer in 1..10, got {self.report_copies!r}")
        need(isinstance(self.autopilot_sysid, int) and -1 <= self.autopilot_sysid <= 255,
             f"autopilot_sysid must be an integer in -1..255, got {self.autopilot_sysid!r}")

    def _check_numbers(self, need: Callable[[bool, str], None]) -> None:
        """Distances, times and speeds: finite and not negative; the altitudes inside the geofence band."""
        for name in ("altitude_m", "alt_min_m", "alt_max_m", "fence_margin_m", "setpoint_period_s",
                     "setpoint_wall_period_s", "scan_wait_s", "report_wait_s", "report_wait_wall_s",
                     "arrival_tol_m",
                     "resnap_dist_m", "merge_radius_m", "peer_stale_s", "heartbeat_timeout_s",
                     "heartbeat_timeout_wall_s", "failsafe_delay_s", "connect_timeout_s",
                     "healthy_timeout_s", "alt_layer_m", "min_peer_distance_m", "horizontal_separation_m",
                     "takeoff_timeout_s", "arm_retry_s",
                     "return_speed_m_s", "max_home_distance_m"):
            v = getattr(self, name)
            need(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0,
                 f"{name} must be a finite number >= 0, got {v!r}")
        need(self.altitude_m > 0, f"altitude_m must be > 0 m, got {self.altitude_m!r}")
        need(self.alt_min_m <= self.altitude_m <= self.alt_max_m,
             f"altitude_m {self.altitude_m} m must be inside the geofence band [{self.alt_min_m}, {self.alt_max_m}] m")
        need(self.alt_min_m <= self.flight_altitude_m <= self.alt_max_m,
             f"agent {self.agent}'s layer altitude + {self.agent} * alt_layer_m = {self.flight_altitude_m} m "
             f"must be inside the geofence band [{self.alt_min_m}, {self.alt_max_m}] m")
        need(self.return_speed_m_s > 0, f"return_speed_m_s must be > 0, got {self.return_speed_m_s!r}")
        need(not (self.start == "team" and self.swarm.lower() == "none"),
             "start team waits for the ground station's team command on the swarm link, but swarm is "
             "none: use --start now for a lone vehicle, or give a swarm link")
        need(self.setpoint_period_s > 0 and self.setpoint_wall_period_s > 0, "setpoint periods must be > 0")
        need(self.resnap_dist_m >= self.arrival_tol_m,
             f"resnap_dist_m {self.resnap_dist_m} must be >= arrival_tol_m {self.arrival_tol_m}")
        need(isinstance(self.steps, int) and self.steps >= 0, f"steps must be an integer >= 0, got {self.steps!r}")

    def _check_links(self, need: Callable[[bool, str], None]) -> None:
        """Ports, connection strings and the area origin, checked before anything is opened."""
        for name in ("offboard_port_base", "swarm_port_base"):
            p = getattr(self, name)
            need(isinstance(p, int) and 1024 <= p + self.agent <= 65535, f"{name} {p} + agent is not a port")
        for name in ("autopilot", "swarm", "ranging"):  # checked here, before anything is opened
            text = getattr(self, name)
            if text and not (name != "autopilot" and text.lower() == "none"):
                try:
                    parse_connection(text)
                except ValueError as exc:
                    need(False, f"{name}: {exc}")
        if self.area_origin:  # checked here, so a bad origin is refused before connecting
            try:
                origin = parse_area_origin(self.area_origin)
            except ValueError as exc:
                need(False, str(exc))
            else:
                need(not (origin.lat_deg == 0.0 and origin.lon_deg == 0.0),
                     "area_origin 0,0 is a placeholder (the Gulf of Guinea), not a field: give the area "
                     "corner's LAT,LON,ALT")
                need(ORIGIN_ALT_MIN_M <= origin.alt_m <= ORIGIN_ALT_MAX_M,
                     f"area_origin altitude {origin.alt_m:g} m is not a ground altitude (AMSL, "
                     f"{ORIGIN_ALT_MIN_M:g}..{ORIGIN_ALT_MAX_M:g} m): is it in feet, or a latitude?")

    # -- derived -----------------------------------------------------------------------------
    @property
    def sysid(self) -> int:
        """This vehicle's id in the team (on the swarm link): agent + 1."""
        return self.agent + 1

    @property
    def link_sysid(self) -> int:
        """The autopilot sysid the link expects (0: learn it from the first HEARTBEAT)."""
        if self.autopilot_sysid == -1:
            return 0
        return self.autopilot_sysid or self.agent + 1

    @property
    def flight_altitude_m(self) -> float:
        """This agent's altitude layer above home (m): altitude_m + agent * alt_layer_m."""
        return self.altitude_m + self.agent * self.alt_layer_m

    @property
    def autopilot_url(self) -> str:
        """The autopilot link's connection string, written as ``backend`` needs it."""
        return connection_for(self.backend, self.autopilot or f"udpin:127.0.0.1:{self.offboard_port_base + self.agent}")

    @property
    def swarm_url(self) -> str | None:
        """The swarm link's connection string (pymavlink's form), or None for no swarm."""
        if self.swarm.lower() == "none":
            return None
        return connection_for("pymavlink", self.swarm or f"udpin:127.0.0.1:{self.swarm_port_base + self.agent}")

    @property
    def ranging_url(self) -> str | None:
        """None: search-only; "": the autopilot link; else a separate link (pymavlink's form)."""
        if self.ranging.lower() == "none":
            return None
        return connection_for("pymavlink", self.ranging) if self.ranging else ""

    def replace(self, **changes: Any) -> ControllerConfig:
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, d: dict[str, Any], source: str = "configuration") -> ControllerConfig:
        known = {f.name: f for f in dataclasses.fields(cls)}
        d = dict(d)
        for old, new in RENAMED.items():
            if old in d:
                if new in d:
                    raise ValueError(f"{source}: both {old} (the old name) and {new} are set; keep {new}")
                msg = f"{source}: controller setting {old} is now {new}; rename it (the old name goes away)"
                warnings.warn(msg, DeprecationWarning, stacklevel=2)
                log.warning("%s", msg)
                d[new] = d.pop(old)
        unknown = sorted(set(d) - set(known))
        if unknown:
            raise ValueError(f"{source}: unknown controller setting(s) {unknown}; known: {sorted(known)}")
        kw: dict[str, Any] = {}
        for k, v in d.items():
            typ = type(known[k].default)
            if typ is float and isinstance(v, int) and not isinstance(v, bool):
                v = float(v)
            if not isinstance(v, typ) or (typ is int and isinstance(v, bool)):
                raise ValueError(f"{source}: {k} must be {typ.__name__}, got {v!r}")
            kw[k] = v
        return cls(**kw)


def parse_area_origin(text: str) -> GeodeticOrigin:
    """``"LAT,LON,ALT"`` (deg, deg, m AMSL) -> :class:`GeodeticOrigin`, which checks the
    ranges; ``ValueError`` for anything else."""
    try:
        lat, lon, alt = (float(p) for p in str(text).split(","))
    except ValueError:
        raise ValueError(f"area_origin must be LAT,LON,ALT (deg, deg, m), got {text!r}") from None
    return GeodeticOrigin(lat, lon, alt)


def load_toml(path: str | Path) -> dict[str, Any]:
    """The controller settings of a TOML file: its ``[controller]`` table, or its top level."""
    if sys.version_info >= (3, 11):
        import tomllib
    else:  # pragma: no cover - Python 3.10
        import tomli as tomllib
    p = Path(path)
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise FileNotFoundError(f"controller config {p} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"controller config {p} is not valid TOML: {exc}") from exc
    table = data.get("controller", data)
    if not isinstance(table, dict):
        raise ValueError(f"controller config {p}: [controller] must be a table")
    return dict(table)
