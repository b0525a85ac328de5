"""Configuration of the sitl: frozen dataclasses, every field documented once.

The argparse options of ``python -m mav_sat.sitl`` are generated from these dataclasses (through
``mav_sat._util.cli_options.add_dataclass_options``), so help text and defaults cannot drift from the
code. Parsing helpers for the few structured options (faults, area origin, fault events)
live here too, and raise ``ValueError`` naming what was expected and what came.

Imports: the standard library and ``mav_sat._util.validate`` (itself standard library only;
``mav_sat._util.cli_options`` is used by ``__main__``, not here).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, fields
from typing import Literal, get_args

from mav_sat._util.validate import lat_lon_in_range, requirement

#: Link kinds that faults can be applied to.
LinkKind = Literal["offboard", "gcs", "swarm", "ranging"]
#: Whose behaviour the fake autopilot imitates.
PersonaName = Literal["px4", "ardupilot"]
#: The real firmware the world around real autopilots runs with (``python -m mav_sat.sitl.realworld``).
Stack = Literal["px4-sih", "arducopter"]
LINK_KINDS: tuple[LinkKind, ...] = get_args(LinkKind)
PERSONAS: tuple[PersonaName, ...] = get_args(PersonaName)
STACKS: tuple[Stack, ...] = get_args(Stack)

#: Component id the world (episode announcements) uses under each vehicle's sysid:
#: MAV_COMP_ID_ONBOARD_COMPUTER (191).
WORLD_COMPID = 191
#: The world's identity when it sends the team command as a ground station would (GCS 255/190).
TEAM_GCS_SYSID, TEAM_GCS_COMPID = 255, 190
#: Component id of each vehicle's ranging sensor: MAV_COMP_ID_PERIPHERAL (158).
RANGING_COMPID = 158
#: Component id of each vehicle's autopilot: MAV_COMP_ID_AUTOPILOT1.
AUTOPILOT_COMPID = 1


@dataclass(frozen=True)
class VehicleLimits:
    """Point-mass dynamics limits of every simulated vehicle.

    The horizontal defaults are PX4's multicopter position controller's (MPC_XY_P,
    MPC_XY_VEL_MAX, MPC_ACC_HOR, MPC_JERK_MAX), with which the fake runs about one 1 s decision
    behind the policy's 3 m moves as PX4 SIH and ArduCopter do (mav_sat/sitl/dynamics.py;
    docs/real-autopilots.md gives the measured lag of all three).

    Attributes:
        max_speed_m_s: Horizontal speed limit (m/s).
        max_accel_m_s2: Horizontal acceleration limit (m/s^2).
        position_gain_1_s: Proportional gain from horizontal position error to desired
            velocity (1/s): a target moving at v m/s is followed about v / gain metres behind.
        velocity_time_constant_s: Time constant of the horizontal velocity's response to the
            desired velocity (s).
        max_jerk_m_s3: Limit of the change of the horizontal acceleration (m/s^3).
        vertical_gain_1_s: Proportional gain from altitude error to desired climb rate (1/s).
        climb_rate_m_s: Maximum climb rate (m/s).
        descent_rate_m_s: Maximum descent rate away from the ground (m/s).
        land_speed_m_s: Descent rate during the last part of a landing (m/s).
        land_slow_alt_m: Altitude below which a landing descends at land_speed_m_s (m).
        vertical_accel_m_s2: Vertical acceleration limit (m/s^2).
        max_alt_m: Highest altitude above home a setpoint may ask for (m); above is rejected.
        max_setpoint_dist_m: Largest horizontal distance from home a setpoint may ask for
            (m); farther is rejected as absurd.
    """

    max_speed_m_s: float = 12.0
    max_accel_m_s2: float = 3.0
    position_gain_1_s: float = 0.95
    velocity_time_constant_s: float = 0.25
    max_jerk_m_s3: float = 8.0
    vertical_gain_1_s: float = 6.0
    climb_rate_m_s: float = 3.0
    descent_rate_m_s: float = 1.5
    land_speed_m_s: float = 0.7
    land_slow_alt_m: float = 2.0
    vertical_accel_m_s2: float = 10.0
    max_alt_m: float = 500.0
    max_setpoint_dist_m: float = 10000.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"VehicleLimits.{f.name} must be a finite number > 0, got {v!r}")


@dataclass(frozen=True)
class FaultSpec:
    """Faults injected on one kind of link (optionally one vehicle's link only).

    Loss applies to datagrams in both directions; delay, duplication and corruption to
    datagrams the sitl sends. Drawn from the sitl's seeded fault generator.

    Attributes:
        loss: Probability that a datagram is dropped (0..1).
        delay_ms: Delay added to every outgoing datagram, in simulated milliseconds.
        dup: Probability that an outgoing datagram is sent twice (0..1).
        corrupt: Probability that one random byte of an outgoing datagram is flipped (0..1).
    """

    loss: float = 0.0
    delay_ms: float = 0.0
    dup: float = 0.0
    corrupt: float = 0.0

    def __post_init__(self) -> None:
        for name in ("loss", "dup", "corrupt"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"fault {name} must be a probability in [0, 1], got {v!r}")
        if not (math.isfinite(self.delay_ms) and self.delay_ms >= 0):
            raise ValueError(f"fault delay_ms must be a finite number >= 0, got {self.delay_ms!r}")

    @property
    def active(self) -> bool:
        return self.loss > 0 or self.delay_ms > 0 or self.dup > 0 or self.corrupt > 0

    def then(self, other: FaultSpec) -> FaultSpec:
        """Both faults in sequence: probabilities of independent events combine, delays add."""
        return FaultSpec(loss=1 - (1 - self.loss) * (1 - other.loss), delay_ms=self.delay_ms + other.delay_ms,
                         dup=1 - (1 - self.dup) * (1 - other.dup),
                         corrupt=1 - (1 - self.corrupt) * (1 - other.corrupt))


@dataclass(frozen=True)
class SitlConfig:
    """Everything one sitl run needs. All times are simulated unless a name says wall.

    Attributes:
        vehicles: Number of vehicles N (also the scenario's n_agents).
        persona: Persona every vehicle imitates (the fake autopilot of PX4 or of ArduPilot).
        speedup: Simulated seconds per wall second; 0 (or "max") runs as fast as possible.
        seed: Seed of the sampled episodes (sample_episodes(scenario, episodes, seed)).
        episodes: Number of episodes to sample from the seed.
        episodes_file: Episodes file to load instead of sampling (see mav_sat.learning.episodes).
        targets: Number of rogue drones M (the scenario's n_targets).
        truth: File to which ground truth is written as JSON lines (one per step plus one
            summary per episode); empty for none.
        flight_alt_m: Flight altitude above home used by the episode readiness rule (m).
        ready_tol_m: Readiness tolerance, horizontal and vertical (m).
        start_when_ready: Start each episode when every vehicle is ready (armed, airborne at
            its start cell and flight altitude, in offboard/guided).
        autostart_delay_s: With --no-start-when-ready, start episode 0 at this simulated
            time and each next one right after the previous.
        exit_when_done: Exit (return 0) a few simulated seconds after the last episode ends.
        duration_s: Stop after this many simulated seconds (0: run until signalled).
        host: Loopback address every socket binds to and sends to.
        offboard_port_base: Vehicle i sends its offboard/API link to host:base+i (PX4: 14540).
        autopilot_port_base: Vehicle i's autopilot socket binds host:base+i (PX4: 14580).
        gcs_port: Every vehicle also sends telemetry to host:gcs_port (ground station).
        gcs_local_port: Local port of the shared ground-station socket (commands go here).
        swarm_port_base: Companion i listens on host:swarm_port_base+i for swarm traffic.
        swarm_hub_port: Local port of the swarm hub socket (companions send here).
        swarm_rate_hz: Rate of each vehicle's GLOBAL_POSITION_INT on the swarm links (Hz), with
            hub_positions.
        hub_positions: The swarm hub sends every vehicle's GLOBAL_POSITION_INT to the other
            companions itself. Off: as on a real mesh, where nothing does, each companion sends
            its own (which the hub relays like any companion traffic).
        area_origin: Geodetic position "LAT,LON,ALT" (deg, deg, m AMSL) of area corner (0, 0);
            on the command line three numbers LAT LON ALT (negative ones too) or
            --area-origin=LAT,LON,ALT.
        home_spread_m: Spacing of vehicle homes along x around the agent start (m); 0 puts
            every home at the scenario's agent start, as in the paper.
        ekf_origin_east_m: Where each vehicle's EKF origin (the origin of its
            LOCAL_POSITION_NED and of SET_POSITION_TARGET_LOCAL_NED) lies east of its home (m).
            Real autopilots set the origin at the first GPS fix and home at arming, so the
            two differ: the default is not zero, so that a client taking home for the origin
            is caught.
            GPS_GLOBAL_ORIGIN gives it; PX4's HOME_POSITION.x/y/z is home relative to it,
            ArduPilot's is always 0.
        ekf_origin_north_m: Where each vehicle's EKF origin lies north of its home (m); see
            ekf_origin_east_m.
        alt_layer_m: Vehicle i's readiness altitude is flight_alt_m + i * alt_layer_m (each
            agent flies its own layer, as the controller does).
        horizontal_separation_m: The team's horizontal separation (the controller's
            --horizontal-separation-m): vehicle i of N is ready at its slot of the start cell,
            bearing 360 i / N deg from x on a circle of radius (sep + 0.5 m) / (2 sin(180 / N
            deg)) around it (the start itself for N = 1 or sep 0).
        apm_streams: Telemetry of the ArduPilot persona before a client asks: stock (HEARTBEAT
            only, as a stock ArduCopter whose MAVn_* stream rates are 0) or configured (as one
            whose stream-rate parameters are set: POSITION 10 Hz, EXT_STAT 2 Hz, EXTRA1 4 Hz ...).
        apm_throttle_low: The ArduPilot persona's pilot throttle stick rests at zero (as in
            ArduCopter SITL), so MAVLink arming passes in STABILIZE too; off: only in GUIDED,
            where ArduCopter skips its throttle checks for MAVLink arming.
        physics_dt_s: Fixed physics step (s); must divide the scenario's dt_s.
        ranging_rate_hz: Rate of each vehicle's OBSTACLE_DISTANCE (Hz).
        range_noise_m: Standard deviation of the ranging noise (m).
        range_dropout: Probability that a true ranging return is missed (0..1).
        range_false_rate: Probability per sector and message of a false return (0..1).
        fault_seed: Seed of the fault and sensor-noise generator.
        signing_key: File with the MAVLink 2 signing key (32 raw bytes or 64 hex digits);
            empty for no signing.
        setpoint_timeout_s: An offboard setpoint stream is lost when no setpoint came for
            this long in simulated time and in wall time (PX4 persona drops to HOLD).
        arm_refuse_s: Refuse arming (MAV_RESULT_TEMPORARILY_REJECTED) for this long in
            simulated time after boot and after each disarm, as real PX4 does while its
            pre-flight checks have not passed (s; 0: arm at once).
        json: Print the shutdown summary as JSON on stdout.
    """

    vehicles: int = 4
    persona: PersonaName = "px4"
    speedup: float = 1.0
    seed: int = 12345
    episodes: int = 10
    episodes_file: str = ""
    targets: int = 2
    truth: str = ""
    flight_alt_m: float = 10.0
    ready_tol_m: float = 0.5
    start_when_ready: bool = True
    autostart_delay_s: float = 5.0
    exit_when_done: bool = False
    duration_s: float = 0.0
    host: str = "127.0.0.1"
    offboard_port_base: int = 14540
    autopilot_port_base: int = 14580
    gcs_port: int = 14550
    gcs_local_port: int = 18570
    swarm_port_base: int = 14700
    swarm_hub_port: int = 14699
    swarm_rate_hz: float = 5.0
    hub_positions: bool = False
    area_origin: str = "47.397742,8.545594,488.0"
    home_spread_m: float = 0.0
    ekf_origin_east_m: float = 3.0
    ekf_origin_north_m: float = -2.0
    alt_layer_m: float = 2.0
    horizontal_separation_m: float = 1.5
    apm_streams: Literal["stock", "configured"] = "stock"
    apm_throttle_low: bool = False
    physics_dt_s: float = 0.01
    ranging_rate_hz: float = 10.0
    range_noise_m: float = 0.0
    range_dropout: float = 0.0
    range_false_rate: float = 0.0
    fault_seed: int = 0
    signing_key: str = ""
    setpoint_timeout_s: float = 1.0
    arm_refuse_s: float = 0.0
    json: bool = False
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    faults: tuple[tuple[str, int | None, FaultSpec], ...] = ()
    kill_heartbeat: tuple[tuple[int, float], ...] = ()
    sensor_blackouts: tuple[tuple[int, float, float], ...] = ()

    def __post_init__(self) -> None:
        need = requirement()

        need(1 <= self.vehicles <= 250, f"--vehicles must be in 1..250, got {self.vehicles}")
        need(self.persona in PERSONAS, f"--persona must be one of {PERSONAS}, got {self.persona!r}")
        need(self.apm_streams in ("stock", "configured"),
             f"--apm-streams must be stock or configured, got {self.apm_streams!r}")
        need(math.isfinite(self.speedup) and self.speedup >= 0,
             f"--speedup must be >= 0 (0 = as fast as possible), got {self.speedup}")
        need(self.episodes >= 1, f"--episodes must be >= 1, got {self.episodes}")
        need(self.targets >= 1, f"--targets must be >= 1, got {self.targets}")
        need(math.isfinite(self.flight_alt_m) and 1.0 <= self.flight_alt_m <= self.limits.max_alt_m,
             f"--flight-alt-m must be in [1, {self.limits.max_alt_m}], got {self.flight_alt_m}")
        need(math.isfinite(self.horizontal_separation_m) and self.horizontal_separation_m >= 0,
             f"--horizontal-separation-m must be a finite number >= 0, got {self.horizontal_separation_m}")
        need(self.ready_tol_m > 0, f"--ready-tol-m must be > 0, got {self.ready_tol_m}")
        need(self.duration_s >= 0, f"--duration-s must be >= 0, got {self.duration_s}")
        for name in ("offboard_port_base", "autopilot_port_base", "swarm_port_base"):
            base = getattr(self, name)
            need(1024 <= base and base + self.vehicles - 1 <= 65535,
                 f"--{name.replace('_', '-')} {base} + {self.vehicles} vehicles leaves 1024..65535")
        for name in ("gcs_port", "gcs_local_port", "swarm_hub_port"):
            p = getattr(self, name)
            need(1024 <= p <= 65535, f"--{name.replace('_', '-')} must be in 1024..65535, got {p}")
        local = [self.autopilot_port_base + i for i in range(self.vehicles)]
        local += [self.gcs_local_port, self.swarm_hub_port]
        need(len(set(local)) == len(local),
             f"local ports overlap: autopilot {self.autopilot_port_base}+i, gcs-local "
             f"{self.gcs_local_port}, swarm-hub {self.swarm_hub_port}; choose distinct ports")
        need(0 < self.physics_dt_s <= 0.1, f"--physics-dt-s must be in (0, 0.1], got {self.physics_dt_s}")
        need(0 < self.swarm_rate_hz <= 100, f"--swarm-rate-hz must be in (0, 100], got {self.swarm_rate_hz}")
        need(0 < self.ranging_rate_hz <= 100,
             f"--ranging-rate-hz must be in (0, 100], got {self.ranging_rate_hz}")
        need(math.isfinite(self.range_noise_m) and self.range_noise_m >= 0,
             f"--range-noise-m must be >= 0, got {self.range_noise_m}")
        for name in ("range_dropout", "range_false_rate"):
            v = getattr(self, name)
            need(0 <= v <= 1, f"--{name.replace('_', '-')} must be a probability, got {v}")
        need(self.home_spread_m >= 0, f"--home-spread-m must be >= 0, got {self.home_spread_m}")
        need(self.setpoint_timeout_s > 0, f"--setpoint-timeout-s must be > 0, got {self.setpoint_timeout_s}")
        need(math.isfinite(self.arm_refuse_s) and self.arm_refuse_s >= 0,
             f"--arm-refuse-s must be >= 0, got {self.arm_refuse_s}")
        parse_area_origin(self.area_origin)
        for i, _ in self.kill_heartbeat:
            need(0 <= i < self.vehicles, f"--kill-heartbeat vehicle {i} is not in 0..{self.vehicles - 1}")
        for i, _, _ in self.sensor_blackouts:
            need(0 <= i < self.vehicles, f"--sensor-blackout vehicle {i} is not in 0..{self.vehicles - 1}")
        for _, veh, _ in self.faults:
            need(veh is None or 0 <= veh < self.vehicles, f"--fault vehicle {veh} is not in 0..{self.vehicles - 1}")

    def fault_for(self, kind: str, vehicle: int | None) -> FaultSpec:
        """The fault spec of one link: a vehicle-specific entry wins over a kind-wide one."""
        found = FaultSpec()
        for k, i, spec in self.faults:
            if k == kind and i is None:
                found = spec
        for k, i, spec in self.faults:
            if k == kind and i is not None and i == vehicle:
                found = spec
        return found


# -- parsing of structured options ----------------------------------------------------------
def parse_area_origin(text: str) -> tuple[float, float, float]:
    """``"LAT,LON,ALT"`` -> (lat_deg, lon_deg, alt_m), validated."""
    parts = text.split(",")
    try:
        lat, lon, alt = (float(p) for p in parts)
    except ValueError:
        raise ValueError(f"--area-origin must be LAT,LON,ALT (degrees, degrees, metres), got {text!r}") from None
    if not (lat_lon_in_range(lat, lon, max_abs_lat_deg=85.0) and -500.0 <= alt <= 9000.0):
        raise ValueError(f"--area-origin {text!r}: need |lat| <= 85, |lon| <= 180, alt in [-500, 9000] m")
    return lat, lon, alt


def parse_fault(text: str) -> tuple[str, int | None, FaultSpec]:
    """``KIND[@VEHICLE]:key=value,...`` with KIND in LINK_KINDS and keys the FaultSpec fields.

    Example: ``offboard@1:loss=0.2,delay_ms=50`` (vehicle 1's offboard link only).
    """
    m = re.fullmatch(r"(\w+)(?:@(\d+))?:(.*)", text.strip())
    if not m:
        raise ValueError(f"--fault must look like KIND[@VEHICLE]:loss=P,delay_ms=D,dup=P,corrupt=P; got {text!r}")
    kind, veh, rest = m.group(1), m.group(2), m.group(3)
    if kind not in LINK_KINDS:
        raise ValueError(f"--fault kind must be one of {LINK_KINDS}, got {kind!r}")
    known = {f.name for f in fields(FaultSpec)}
    kw: dict[str, float] = {}
    for item in filter(None, rest.split(",")):
        key, _, val = item.partition("=")
        if key not in known:
            raise ValueError(f"--fault {text!r}: unknown key {key!r}; known keys: {sorted(known)}")
        try:
            kw[key] = float(val)
        except ValueError:
            raise ValueError(f"--fault {text!r}: {key} needs a number, got {val!r}") from None
    return kind, (int(veh) if veh is not None else None), FaultSpec(**kw)


def parse_kill_heartbeat(text: str) -> tuple[int, float]:
    """``VEHICLE@TIME``: vehicle index (0-based) stops sending HEARTBEAT at simulated TIME (s)."""
    m = re.fullmatch(r"(\d+)@([0-9.]+)", text.strip())
    if not m:
        raise ValueError(f"--kill-heartbeat must be VEHICLE@TIME (index from 0, seconds), got {text!r}")
    return int(m.group(1)), float(m.group(2))


def parse_blackout(text: str) -> tuple[int, float, float]:
    """``VEHICLE@START-END``: vehicle's ranging sensor sends nothing from START to END (s)."""
    m = re.fullmatch(r"(\d+)@([0-9.]+)-([0-9.]+)", text.strip())
    if not m or float(m.group(3)) < float(m.group(2)):
        raise ValueError(f"--sensor-blackout must be VEHICLE@START-END with START <= END (seconds), got {text!r}")
    return int(m.group(1)), float(m.group(2)), float(m.group(3))
