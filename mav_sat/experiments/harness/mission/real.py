"""Real firmware's backend of the mission runner (``mission.runner``): N real autopilots, the world
on its own, N controller processes.

:func:`run_firmware_mission` makes ONE network namespace for the whole mission (the autopilots
README's reason for namespaces: port isolation; a mission's ports cannot collide with another
run's, and nothing inside can reach another address) and starts in it:

* N autopilots (``mav_sat.experiments.harness.firmware``: PX4 SIH from ``PX4_SIH_DIR``, or ArduCopter
  from ``ARDUCOPTER_BIN`` + ``ARDUCOPTER_DEFAULTS``, else ``../shared/autopilots``), instance
  ``instance_base + i``, system id ``i + 1``, each with its own home: homes ``home_spread_m``
  apart in a row 10 m south of the agent start (a row of vehicles on a field), the team sharing one
  ``area_origin``; PX4's lock files ``/tmp/px4_lock-N`` are shared across namespaces, so the
  instance numbers are an option (default 1..N: away from a developer's 0 and, up to N = 4, from
  the tests' 5-9; PX4's start script would send every instance above 9 to one companion port,
  14549, so those start from a copy of its ``etc`` without that line: a team takes no 10 and no
  two instances 40 apart, e.g. 0..9, 11..39, 51..58);
* the world around them (``python -m mav_sat.sitl.realworld``: rogue drones, each companion's LiDAR
  returns on its ranging link, the swarm relay, team starts, truth from the autopilots' reports);
* N controllers (``mav-sat fly``), each on its autopilot's companion link, its ranging link
  (``udpin:127.0.0.1:14800+i``) and the swarm link (``udpin:127.0.0.1:14700+i``).

PX4 refuses to arm until it reports STANDBY with a position, so a controller starts only once
its PX4 does (as a pilot waits); ArduCopter boots on once its SERIAL0 client (the controller)
connects. After the episodes the controllers land and exit; then everything is stopped by PID
(process groups), the autopilots' work folders (logs, ULogs, eeprom) deleted and the namespace
closed. The result is the fake mission's (``sitl_mean_f``, ``sim_mean_f``, ``ratio``, ...) plus
``outside_area_samples`` (reported positions outside the area, all vehicles), ``min_separation_m``
(smallest 3-D distance between two airborne vehicles, from the reports), each vehicle's decision
arrival error p50/p99 (the controllers' own), the speed factor, wall time and host load.

Imports: the standard library and ``mav_sat`` (of the sitl its configuration only: it runs as a process).
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mav_sat._util.validate import requirement
from mav_sat.experiments.harness.mission.common import Faults, MissionTeam, _truth_current_episode
from mav_sat.experiments.harness.mission.runner import Backend, During, Mission, faults_world_fields, run
from mav_sat.sitl.config import SitlConfig, sitl_argv

log = logging.getLogger(__name__)

__all__ = ["LATTICE_PARAMS", "FirmwareMissionConfig", "run_firmware_mission", "stack_params", "vehicle_params"]

#: The team's area origin: PX4's default home (any point does; every home is placed from it).
AREA_ORIGIN = (47.397742, 8.545594, 488.0)
#: Agent 0's flight altitude (m above home; agent i flies FLIGHT_ALT_M + i * alt_layer_m).
FLIGHT_ALT_M = 10.0
RANGING_PORT_BASE = 14800
SWARM_PORT_BASE = 14700
SWARM_HUB_PORT = 14699
#: Wall seconds without new truth (after the first episode started) that end a mission as stalled.
STALL_S = 240.0
#: Parameters each stack gets before ``autopilot_params`` (which override them by name): what a
#: vehicle needs to follow the policy's lattice, 3 m every 1 s. ArduCopter's defaults shape each
#: GUIDED move with 2.5 m/s^2 and a jerk of 5 m/s^3, and it ran 2.4-3.4 m (p50) behind its cells
#: (p99 4.5 m), which lost one episode of six to a target detected a decision late (24 of 43);
#: the top of both documented ranges (WPNAV_ACCEL 50-500 cm/s^2, PSC_JERK_XY 1-20 m/s^3) brings
#: it to 1.8-1.9 m (p99 2.4-2.9 m) in twelve-episode missions, less than PX4 SIH at its
#: defaults (2.0-2.3 m, p99 3.4-3.9 m).
#: docs/deploy.md section 6 has the runs; results/edge_overshoot_arducopter_tuned.json the
#: overshoot at the area's edge, which the fence margin must absorb.
LATTICE_PARAMS: dict[str, tuple[tuple[str, float], ...]] = {
    "px4-sih": (),
    "arducopter": (("WPNAV_ACCEL", 500.0), ("PSC_JERK_XY", 20.0)),
}


@dataclass(frozen=True)
class FirmwareMissionConfig(MissionTeam):
    """One mission on real firmware.

    The team and its episodes (:class:`MissionTeam`), and

    Attributes:
        stack: px4-sih or arducopter.
        speed_factor: the autopilots' simulation speed-up (PX4_SIM_SPEED_FACTOR, ArduCopter --speedup).
        instance_base: first instance number (PX4 lock files are per number).
        home_spread_m: distance between neighbouring homes (m).
        alt_layer_m: height between the agents' layers (m; the controller's --alt-layer-m).
        ready_tol_m: the world's readiness tolerance (m).
        resnap_dist_m: the controllers' ``--resnap-dist-m``: the real stacks run about one
            decision behind (arrival error p99 up to ~4.5 m on 3 m moves), so the fake's 2 m
            retakes the lattice cell from the lagging position on most moves and the team's
            path leaves the policy's; 5 m keeps the commanded path (a vehicle farther than that
            from its cell is still re-snapped).
        scan_wait_s, report_wait_s: the controllers' ``--scan-wait-s`` / ``--report-wait-s``.
            The controller's defaults (0.04 s, 0.1 s) suit the fake, whose sped-up clock makes
            them a few wall milliseconds; at speed factor 1 beside four autopilots on two cores
            the world's scan of a decision time missed 0.04 s on 4-21 % of PX4 SIH decisions
            (results/mission_firmware.json of 6c2abc0), and a link delay of 100 ms (the fault
            set) missed it on every one: a LiDAR driver on a companion computer has tens of ms
            of latency as well.
        autopilot_params: parameters set on every autopilot at start (PX4 ``PX4_PARAM_*``,
            ArduCopter an extra defaults file), over the stack's ``LATTICE_PARAMS`` and each
            vehicle's failsafe and RTL-altitude parameters (:func:`vehicle_params`; a name in
            both takes the value here).
        faults: faults the world applies (range noise/dropout/false returns; loss, delay, dup,
            corrupt on the ranging and swarm links; not on the autopilot links).
        workdir: logs, truth, episodes file (default: a temporary folder; kept).
        record: rerun recording to write (.rrd).
        keep_logs: a folder that keeps each autopilot's own flight log (``uav_<i>.ulg`` / ``uav_<i>.bin``,
            :mod:`mav_sat.flightlog`) before its work folder is deleted; with ``record`` the logs are
            merged into the recording and their per-flight figures written beside it.
        extra_fly_args: more ``mav-sat fly`` arguments for every controller.
        kill_after_s: SIGKILL every controller at once this many wall seconds after the first
            scored step (0: never), then leave the vehicles to their autopilots' own failsafe for
            ``kill_wait_s`` and end: the world's reports then say where each came down (``final``)
            and the smallest 3-D distance between two airborne vehicles (``min_separation_m``).
        kill_wait_s: wall seconds the autopilots get after the kill.
        controller_prefix: a command each controller is started through inside the namespace,
            which execs it (e.g. ``taskset -c 1``: every controller on one shared core);
            ``{agent}`` in it becomes the agent's index.
    """

    stack: str = field(kw_only=True)
    speed_factor: float = 1.0
    instance_base: int = 1
    home_spread_m: float = 5.0
    alt_layer_m: float = 3.0
    ready_tol_m: float = 1.0
    resnap_dist_m: float = 5.0
    scan_wait_s: float = 0.15
    report_wait_s: float = 0.25
    autopilot_params: tuple[tuple[str, float], ...] = ()
    faults: Faults = field(default_factory=Faults)
    workdir: str | None = None
    record: str | None = None
    keep_logs: str | None = None
    extra_fly_args: tuple[str, ...] = ()
    kill_after_s: float = 0.0
    kill_wait_s: float = 150.0
    controller_prefix: tuple[str, ...] = ()

    @property
    def speed(self) -> float:
        return self.speed_factor

    def __post_init__(self) -> None:  # the messages name the options of ``mav-sat mission``
        need = requirement()
        need(self.stack in LATTICE_PARAMS, f"--firmware must be one of {sorted(LATTICE_PARAMS)}, got {self.stack!r}")
        need(1 <= self.vehicles <= 10, f"--vehicles must be in 1..10 on real firmware, got {self.vehicles}")
        super().__post_init__()
        need(self.instance_base >= 0, f"--instance-base must be >= 0, got {self.instance_base}")
        team = range(self.instance_base, self.instance_base + self.vehicles)
        need(self.stack != "px4-sih" or not any(i == 10 or i - 40 in team for i in team),
             f"--instance-base {self.instance_base} with {self.vehicles} vehicles: PX4 instance i sends its companion "
             "link to UDP 14540 + i, the ground station's 14550 for 10 and instance i - 40's own 14580 + (i - 40); "
             "PX4 teams need no instance 10 and no two 40 apart, e.g. 0..9, 11..39 or 51..58")
        need(self.faults.kill is None, "--faults kill= is the fake's only")


def stack_params(stack: str, overrides: tuple[tuple[str, float], ...] = ()) -> dict[str, float]:
    """The parameters a mission sets on each autopilot of ``stack``: its ``LATTICE_PARAMS``,
    then ``overrides`` (a name in both takes the override's value)."""
    return {**dict(LATTICE_PARAMS.get(stack, ())), **dict(overrides)}


def vehicle_params(stack: str, agent: int, layer_alt_m: float,
                   overrides: tuple[tuple[str, float], ...] = ()) -> dict[str, float]:
    """The parameters a mission sets on vehicle ``agent``'s autopilot: the stack's
    ``LATTICE_PARAMS``, then what the controller's pre-flight checks ask for (the autopilot's own
    return on a lost companion; its RTL altitude at the agent's layer ``layer_alt_m``, so that no two
    vehicles return in one layer; ``mav_sat.onboard.controller.preflight.failsafe_params``), then
    ``overrides``. The companion speaks as the vehicle's system, ``agent + 1``."""
    from mav_sat.onboard.controller.preflight import failsafe_params

    flavour = "px4" if stack == "px4-sih" else "ardupilot"
    return {**dict(LATTICE_PARAMS.get(stack, ())), **failsafe_params(flavour, layer_alt_m, agent + 1),
            **dict(overrides)}


def homes_area(n: int, start: tuple[float, float], spread_m: float, area_x_m: float,
               behind_m: float = 10.0) -> list[tuple[float, float]]:
    """Homes in the area frame: a row along x, ``spread_m`` apart, centred ``behind_m`` south of
    the agent start. Not through the start itself: a vehicle flying from its home to the start
    cell then passed over the next one's home while that one was still climbing (1.7 m apart,
    measured on PX4 SIH); from a row beside the start no path crosses another home."""
    sx, sy = start
    return [(min(max(sx + (i - (n - 1) / 2.0) * spread_m, 0.0), area_x_m), max(0.0, sy - behind_m))
            for i in range(n)]


def _load() -> list[float]:
    try:
        return [round(x, 2) for x in os.getloadavg()]
    except OSError:
        return []


def _keep_autopilot_logs(aps: list[Any], stack: str, dest: Path) -> dict[str, Path]:
    """Copy each stopped autopilot's flight log into ``dest`` (``uav_<i>.ulg|.bin``), then delete its
    work folder (as ``FirmwareInstance.stop`` would have); returns the flight log per agent id."""
    import shutil

    from mav_sat.flightlog.files import keep_logs

    kept: dict[str, Path] = {}
    for i, inst in enumerate(aps):
        if inst.workdir is None:
            continue
        got = keep_logs(inst.workdir, stack, dest, f"uav_{i}")
        if got:
            kept[f"uav_{i}"] = got[0]
        else:
            log.warning("autopilot %d wrote no flight log (never armed?)", i)
        shutil.rmtree(inst.workdir, ignore_errors=True)
    return kept


def _merge_flight_logs(record: str, kept: dict[str, Path]) -> dict[str, Any]:
    """The kept logs into the merged recording, their figures beside it (``mav_sat.flightlog``); a log
    that cannot be merged is said in the result (``error``), and the mission's result stands."""
    from mav_sat.flightlog import FlightLogError, merge_flight_logs

    try:
        res = merge_flight_logs(record, kept, AREA_ORIGIN)
    except FlightLogError as exc:
        log.warning("flight logs not merged into %s: %s", record, exc)
        return {"error": str(exc)}
    return {"alignment": res.alignments, "figures_files": [str(p) for p in res.figures_paths or ()]}


def _wait_px4_ready(ns: Any, sysids: list[int], timeout_s: float) -> set[int]:
    """Wait (bounded) until every PX4 reports STANDBY and a global position on the ground-station
    port (14550, inside ``ns``); returns the system ids that did."""
    from pymavlink import mavutil

    with ns.entered():
        conn = mavutil.mavlink_connection("udpin:0.0.0.0:14550", source_system=245, source_component=190)
    standby: set[int] = set()
    position: set[int] = set()
    deadline = time.monotonic() + timeout_s
    try:
        while time.monotonic() < deadline and not (standby >= set(sysids) and position >= set(sysids)):
            m = conn.recv_match(type=["HEARTBEAT", "GLOBAL_POSITION_INT"], blocking=True, timeout=0.5)
            if m is None or m.get_srcSystem() not in sysids or m.get_srcComponent() != 1:
                continue
            if m.get_type() == "HEARTBEAT":
                if m.system_status == 3:
                    standby.add(m.get_srcSystem())
            elif m.lat != 0 or m.lon != 0:
                position.add(m.get_srcSystem())
    finally:
        conn.close()
    return standby & position


class FirmwareBackend(Backend):
    """N autopilots in one network namespace, the world on its own, controllers on their links."""

    workdir_prefix = "mav_sat_fwmission_"
    stall_s = STALL_S
    stall_after_first_episode = True
    stop_timeout_s = 20.0

    def __init__(self, cfg: FirmwareMissionConfig) -> None:
        from mav_sat.experiments.harness.netns import NetNamespace

        super().__init__(cfg)
        self.cfg: FirmwareMissionConfig = cfg
        self.truth_label = f"truth from the {cfg.stack} autopilots' reports"
        self.instances = [cfg.instance_base + i for i in range(cfg.vehicles)]
        self.flavour = "px4" if cfg.stack == "px4-sih" else "ardupilot"
        self.params = stack_params(cfg.stack, cfg.autopilot_params)
        self.per_vehicle = [vehicle_params(cfg.stack, i, FLIGHT_ALT_M + i * cfg.alt_layer_m, cfg.autopilot_params)
                            for i in range(cfg.vehicles)]
        self.fw: Any = None
        self.homes_xy: list[tuple[float, float]] = []
        self.load_start = _load()
        self.aps: list[Any] = []
        self.kept: dict[str, Path] = {}
        self.killed_at: float | None = None
        self.first_step_wall: float | None = None
        self.ns_factory = NetNamespace
        self.ns: Any = None

    def load_policy(self) -> Any:
        from mav_sat.experiments.harness.firmware import find_firmware
        from mav_sat.learning.scenario import Scenario
        from mav_sat.policy import load_policy

        cfg = self.cfg
        self.fw, why = find_firmware(cfg.stack)
        if self.fw is None:
            raise RuntimeError(why)
        return load_policy(cfg.policy, expect_scenario=Scenario(n_agents=cfg.vehicles))

    def prepare(self, m: Mission) -> None:
        sc = m.scenario
        self.homes_xy = homes_area(self.cfg.vehicles, sc.agent_start_m, self.cfg.home_spread_m, sc.area_x_m)

    def deadline_s(self, scenario: Any, n_episodes: int) -> float:
        t_ep_wall = (scenario.horizon_steps * scenario.dt_s + 20.0) / self.cfg.speed_factor
        return 120.0 / min(1.0, self.cfg.speed_factor) + 3.0 * n_episodes * t_ep_wall + 60.0

    def land_wait_s(self) -> float:
        return 120.0 / min(1.0, self.cfg.speed_factor)

    def world_argv(self, m: Mission) -> list[str]:
        cfg = self.cfg
        world = SitlConfig(vehicles=cfg.vehicles, targets=m.scenario.n_targets, episodes_file=str(m.episodes_file),
                           truth=str(m.truth), json=True, area_origin=_origin_text(), alt_layer_m=cfg.alt_layer_m,
                           ready_tol_m=cfg.ready_tol_m, swarm_hub_port=SWARM_HUB_PORT, swarm_port_base=SWARM_PORT_BASE,
                           **faults_world_fields(cfg.faults, ("ranging", "swarm")))
        return [sys.executable, "-m", "mav_sat.sitl.realworld", "--firmware", cfg.stack,
                "--instances", ",".join(map(str, self.instances)), f"--speedup={cfg.speed_factor!r}",
                "--homes-m=" + " ".join(f"{x!r},{y!r}" for x, y in self.homes_xy),
                "--ranging-port-base", str(RANGING_PORT_BASE), *sitl_argv(world, world=True)]

    def controller(self, m: Mission, i: int) -> dict[str, Any]:
        cfg = self.cfg
        return {"autopilot": self.fw.companion_url(self.instances[i]), "flavour": self.flavour,
                "swarm": f"udpin:127.0.0.1:{SWARM_PORT_BASE + i}",
                "ranging": f"udpin:127.0.0.1:{RANGING_PORT_BASE + i}",
                "area_origin": _origin_text(), "altitude_m": FLIGHT_ALT_M, "alt_layer_m": cfg.alt_layer_m,
                "resnap_dist_m": cfg.resnap_dist_m, "scan_wait_s": cfg.scan_wait_s, "report_wait_s": cfg.report_wait_s}

    def start_vehicles(self, m: Mission) -> None:
        """Each autopilot at its home in the namespace; PX4 refuses to arm until it reports STANDBY
        with a position, so the controllers start only once every PX4 does (as a pilot waits)."""
        from mav_sat.experiments.harness.firmware import FirmwareInstance
        from mav_sat.onboard.frames import GeodeticOrigin, area_to_geodetic

        origin = GeodeticOrigin(*AREA_ORIGIN)
        homes = [tuple(float(v) for v in area_to_geodetic(x, y, 0.0, origin)) for x, y in self.homes_xy]
        self.ns = self.ns_factory()
        for i, inst_no in enumerate(self.instances):
            self.aps.append(FirmwareInstance(self.fw, self.ns, inst_no, speedup=self.cfg.speed_factor,
                                             home=homes[i], params=self.per_vehicle[i],  # type: ignore[arg-type]
                                             workdir=m.work / f"autopilot{i}", sysid_override=i + 1).start())
        if self.cfg.stack == "px4-sih":
            n = self.cfg.vehicles
            ready = _wait_px4_ready(self.ns, [i + 1 for i in range(n)], 90.0)
            if len(ready) < n:
                raise RuntimeError(f"PX4 not ready (STANDBY with a position) within 90 s: only sysids {sorted(ready)}; "
                                   f"{self.aps[0].log_tail(600)}")

    def world_prefix(self) -> list[str]:
        return list(self.ns.nsenter_prefix())

    def controller_prefix(self, i: int) -> list[str]:
        return [*self.ns.nsenter_prefix(), *super().controller_prefix(i)]

    def during(self, m: Mission, done: list[dict[str, Any]]) -> During:
        """``kill_after_s``: SIGKILL every controller at once that long after the first scored
        step, then leave the vehicles to their autopilots' failsafe for ``kill_wait_s``."""
        cfg = self.cfg
        if cfg.kill_after_s <= 0:
            return ""
        if self.killed_at is not None:
            return "end" if time.monotonic() - self.killed_at >= cfg.kill_wait_s else "wait"
        if self.first_step_wall is None and _truth_current_episode(m.truth) is not None:
            self.first_step_wall = time.monotonic()
        if self.first_step_wall is not None and time.monotonic() - self.first_step_wall >= cfg.kill_after_s:
            for c in m.ctls:
                if c.alive():
                    os.kill(c.proc.pid, signal.SIGKILL)
            self.killed_at = time.monotonic()
            m.note = f"every controller SIGKILLed {cfg.kill_after_s:g} s after the first scored step"
            log.warning(m.note)
            return "wait"
        return ""

    def close(self, m: Mission) -> None:
        """The autopilots stopped (their work folders deleted, or their logs kept), the namespace closed."""
        for i, inst in enumerate(self.aps):
            try:
                inst.stop(timeout_s=10.0, keep_workdir=self.cfg.keep_logs is not None)
            except Exception:  # noqa: BLE001 - stop the others too
                log.exception("stopping autopilot %d", i)
        if self.ns is not None:
            self.ns.close()
        if self.cfg.keep_logs is not None:
            self.kept = _keep_autopilot_logs(self.aps, self.cfg.stack, Path(self.cfg.keep_logs))

    def head(self) -> dict[str, Any]:
        cfg = self.cfg
        return {"vehicles": cfg.vehicles, "policy": str(cfg.policy), "autopilot": cfg.stack,
                "speed_factor": cfg.speed_factor, "instances": self.instances, "autopilot_params": self.params,
                "vehicle_params": self.per_vehicle, "homes_xy": [list(h) for h in self.homes_xy],
                "alt_layer_m": cfg.alt_layer_m}

    def figures(self, m: Mission, world: dict[str, Any], controllers: list[dict[str, Any] | None]) -> dict[str, Any]:
        merged = _merge_flight_logs(self.cfg.record, self.kept) if self.kept and self.cfg.record else None

        def each(key: str) -> list[Any]:
            return [(s or {}).get(key) for s in controllers]

        return {
            "min_separation_m": world.get("min_separation_m"),
            **{k: each(k) for k in ("arrival_error_m", "late_arrivals", "resnaps", "scan_waits_timed_out",
                                    "report_waits_timed_out", "mean_decision_lag_ms")},
            "flight_logs": {a: str(p) for a, p in self.kept.items()}, "flight_logs_merged": merged,
            "world": world, "note": m.note, "load_start": self.load_start, "load_end": _load(),
            "killed_after_wall_s": None if self.killed_at is None else round(self.killed_at - m.wall0, 2),
            "final": [v.get("final") for v in world.get("vehicles", [])]}


def _origin_text() -> str:
    return ",".join(repr(v) for v in AREA_ORIGIN)


def run_firmware_mission(cfg: FirmwareMissionConfig) -> dict[str, Any]:
    """Fly the mission on real firmware; returns the result (module docstring)."""
    return run(FirmwareBackend(cfg))
