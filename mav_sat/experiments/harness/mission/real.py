"""A mission on real firmware: N real autopilots, the world on its own, N controller processes.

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
  14549, so those start from a copy of its ``etc`` without that line: a team takes no 10 and no two instances 40 apart, e.g. 0..9, 11..39, 51..58);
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

Imports: the standard library, numpy and ``mav_sat`` (``sitl`` only as a process).
"""

from __future__ import annotations

import logging
import math
import os
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat.experiments.harness.mission.common import (
    Faults,
    _Proc,
    _record_sim_and_p1,
    _truth_current_episode,
    _truth_episodes,
    _truth_started,
)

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
class FirmwareMissionConfig:
    """One mission on real firmware.

    Attributes:
        vehicles: team size N.
        policy: policy file.
        stack: px4-sih or arducopter.
        episodes, seed, episodes_file: the episodes (as the fake mission).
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

    vehicles: int
    policy: str
    stack: str
    episodes: int | None = 5
    seed: int | None = 12345
    episodes_file: str | None = None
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


def _world_fault_args(f: Faults) -> list[str]:
    out: list[str] = []
    if f.noise_m:
        out += ["--range-noise-m", str(f.noise_m)]
    if f.dropout:
        out += ["--range-dropout", str(f.dropout)]
    if f.false_rate:
        out += ["--range-false-rate", str(f.false_rate)]
    spec = ",".join(f"{k}={v}" for k, v in (("loss", f.loss), ("delay_ms", f.delay_ms), ("dup", f.dup),
                                             ("corrupt", f.corrupt)) if v)
    if spec:
        out += ["--fault", f"ranging:{spec}", "--fault", f"swarm:{spec}"]
    return out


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


def run_firmware_mission(cfg: FirmwareMissionConfig) -> dict[str, Any]:
    """Fly the mission on real firmware; returns the result (module docstring)."""
    from mav_sat.experiments.harness.firmware import FirmwareInstance, find_firmware
    from mav_sat.experiments.harness.netns import NetNamespace
    from mav_sat.learning.episodes import resolve_episodes, save_episodes_file
    from mav_sat.learning.scenario import Scenario
    from mav_sat.learning.training import evaluate_policy
    from mav_sat.onboard.frames import GeodeticOrigin, area_to_geodetic
    from mav_sat.policy import load_policy

    fw, why = find_firmware(cfg.stack)
    if fw is None:
        raise RuntimeError(why)
    if not (math.isfinite(cfg.speed_factor) and cfg.speed_factor > 0):
        raise ValueError(f"--speedup must be > 0, got {cfg.speed_factor}")
    n = cfg.vehicles
    instances = [cfg.instance_base + i for i in range(n)]
    params = stack_params(cfg.stack, cfg.autopilot_params)
    per_vehicle = [vehicle_params(cfg.stack, i, FLIGHT_ALT_M + i * cfg.alt_layer_m, cfg.autopilot_params)
                   for i in range(n)]
    if cfg.stack == "px4-sih" and any(i == 10 or i - 40 in instances for i in instances):
        raise ValueError(f"PX4 instances {instances}: instance i sends its companion link to UDP 14540 + i, the "
                         "ground station's 14550 for 10 and instance i - 40's own 14580 + (i - 40): use a team "
                         "without 10 and without two instances 40 apart, e.g. 0..9, 11..39 or 51..58 "
                         "(--instance-base)")
    policy = load_policy(cfg.policy, expect_scenario=Scenario(n_agents=n))
    sc = policy.scenario
    episodes = resolve_episodes(sc, cfg.episodes, cfg.seed, cfg.episodes_file)
    sim_f = evaluate_policy(policy, episodes)
    work = Path(cfg.workdir or tempfile.mkdtemp(prefix="mav_sat_fwmission_")).resolve()
    work.mkdir(parents=True, exist_ok=True)
    ep_file, truth = work / "episodes.json", work / "truth.jsonl"
    save_episodes_file(ep_file, episodes)
    origin = GeodeticOrigin(*AREA_ORIGIN)
    homes_xy = homes_area(n, sc.agent_start_m, cfg.home_spread_m, sc.area_x_m)
    homes = [tuple(float(v) for v in area_to_geodetic(x, y, 0.0, origin)) for x, y in homes_xy]
    origin_arg = ",".join(repr(v) for v in AREA_ORIGIN)
    flavour = "px4" if cfg.stack == "px4-sih" else "ardupilot"
    load_start = _load()

    rec_parts: list[Path] = []
    rec_args: dict[str, list[str]] = {}
    rid = ""
    world_rec: list[str] = []
    if cfg.record:
        from mav_sat.viz import RecordingOptions

        parts_dir = work / "rrd"
        base = RecordingOptions(save_path=Path(cfg.record), headless=True, blueprint=False)
        world_part = base.for_part("sitl", parts_dir)
        rid = world_part.recording_id or ""
        base = RecordingOptions(save_path=Path(cfg.record), headless=True, recording_id=rid, blueprint=False)
        world_rec = world_part.cli_args()
        rec_parts = [parts_dir / "sitl.rrd"]
        for i in range(n):
            rec_args[f"uav_{i}"] = base.for_part(f"uav_{i}", parts_dir).cli_args()
            rec_parts.append(parts_dir / f"uav_{i}.rrd")

    world_cmd = [sys.executable, "-m", "mav_sat.sitl.realworld", "--firmware", cfg.stack,
                 "--instances", ",".join(map(str, instances)), "--speedup", str(cfg.speed_factor),
                 "--vehicles", str(n), "--targets", str(sc.n_targets), "--episodes-file", str(ep_file),
                 "--truth", str(truth), "--json", f"--area-origin={origin_arg}",
                 "--homes-m", " ".join(f"{x!r},{y!r}" for x, y in homes_xy), "--alt-layer-m", str(cfg.alt_layer_m),
                 "--ready-tol-m", str(cfg.ready_tol_m), "--swarm-hub-port", str(SWARM_HUB_PORT),
                 "--swarm-port-base", str(SWARM_PORT_BASE), "--ranging-port-base", str(RANGING_PORT_BASE),
                 *_world_fault_args(cfg.faults), *world_rec]
    policy_path = str(Path(cfg.policy).resolve())

    def fly_cmd(i: int, inst: Any) -> list[str]:
        return [sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--policy", policy_path, "--agent", str(i),
                "--autopilot", inst.companion_url, "--flavour", flavour,
                "--swarm", f"udpin:127.0.0.1:{SWARM_PORT_BASE + i}",
                "--ranging", f"udpin:127.0.0.1:{RANGING_PORT_BASE + i}",
                "--vehicles", str(n), "--targets", str(sc.n_targets), f"--area-origin={origin_arg}",
                "--altitude-m", str(FLIGHT_ALT_M), "--alt-layer-m", str(cfg.alt_layer_m),
                "--resnap-dist-m", str(cfg.resnap_dist_m),
                "--scan-wait-s", str(cfg.scan_wait_s), "--report-wait-s", str(cfg.report_wait_s), "--json",
                "--arm",  # the runner is the operator: it gives the go (the world's team command carries none)
                *cfg.extra_fly_args, *rec_args.get(f"uav_{i}", [])]

    n_ep = len(episodes)
    t_ep_wall = (sc.horizon_steps * sc.dt_s + 20.0) / cfg.speed_factor
    boot_s = 120.0 / min(1.0, cfg.speed_factor)
    deadline = time.monotonic() + boot_s + 3.0 * n_ep * t_ep_wall + 60.0
    wall0 = time.monotonic()
    stalled = False
    note = ""
    procs: list[_Proc] = []
    ctls: list[_Proc] = []
    aps: list[Any] = []
    codes: dict[str, int] = {}
    world: _Proc | None = None
    kept: dict[str, Path] = {}
    killed_at: float | None = None
    ns = NetNamespace()
    try:
        for i, inst_no in enumerate(instances):
            aps.append(FirmwareInstance(fw, ns, inst_no, speedup=cfg.speed_factor, home=homes[i],  # type: ignore[arg-type]
                                        params=per_vehicle[i], workdir=work / f"autopilot{i}",
                                        sysid_override=i + 1).start())
        if cfg.stack == "px4-sih":
            ready = _wait_px4_ready(ns, [i + 1 for i in range(n)], 90.0)
            if len(ready) < n:
                raise RuntimeError(f"PX4 not ready (STANDBY with a position) within 90 s: only sysids {sorted(ready)}; "
                                   f"{aps[0].log_tail(600)}")
        world = _Proc("world", world_cmd, work / "world.out", work / "world.log", prefix=ns.nsenter_prefix())
        procs.append(world)
        up = time.monotonic() + 60.0
        while world.alive() and time.monotonic() < up and not _truth_started(truth):
            time.sleep(0.05)
        if not world.alive():
            raise RuntimeError(f"the world exited at once: {(work / 'world.log').read_text(errors='replace')[-800:]}")
        for i, inst in enumerate(aps):
            c = _Proc(f"fly{i}", fly_cmd(i, inst), work / f"fly{i}.out", work / f"fly{i}.log",
                      prefix=ns.nsenter_prefix() + [a.replace("{agent}", str(i)) for a in cfg.controller_prefix])
            ctls.append(c)
            procs.append(c)
        size, grew = -1, time.monotonic()
        first_step_wall: float | None = None
        while time.monotonic() < deadline:
            if cfg.kill_after_s > 0:
                if killed_at is not None:
                    if time.monotonic() - killed_at >= cfg.kill_wait_s:
                        break
                    time.sleep(0.2)
                    continue
                if first_step_wall is None and _truth_current_episode(truth) is not None:
                    first_step_wall = time.monotonic()
                if first_step_wall is not None and time.monotonic() - first_step_wall >= cfg.kill_after_s:
                    for c in ctls:
                        if c.alive():
                            os.kill(c.proc.pid, signal.SIGKILL)
                    killed_at = time.monotonic()
                    note = f"every controller SIGKILLed {cfg.kill_after_s:g} s after the first scored step"
                    log.warning(note)
                    continue
            done = _truth_episodes(truth)
            if len(done) >= n_ep:
                break
            if not world.alive():
                note = "the world exited early"
                break
            if any(not c.alive() for c in ctls):
                note = f"a controller exited early: {[c.name for c in ctls if not c.alive()]}"
                log.warning(note)
                break
            now_size = truth.stat().st_size if truth.exists() else 0
            if now_size != size:
                size, grew = now_size, time.monotonic()
            elif done and time.monotonic() - grew > STALL_S:
                stalled = True
                break
            time.sleep(0.2)
        else:
            note = "deadline reached"
        land_deadline = time.monotonic() + 120.0 / min(1.0, cfg.speed_factor)
        while time.monotonic() < land_deadline and any(c.alive() for c in ctls):
            time.sleep(0.2)
    finally:
        for c in reversed(procs):
            codes[c.name] = c.stop(signal.SIGTERM, 20.0)
        for i, inst in enumerate(aps):
            try:
                inst.stop(timeout_s=10.0, keep_workdir=cfg.keep_logs is not None)
            except Exception:  # noqa: BLE001 - stop the others too
                log.exception("stopping autopilot %d", i)
        ns.close()
        if cfg.keep_logs is not None:
            kept = _keep_autopilot_logs(aps, cfg.stack, Path(cfg.keep_logs))
    wall = time.monotonic() - wall0
    if rec_parts and cfg.record:
        _record_sim_and_p1(cfg, policy, episodes, truth, work / "rrd" / "zz_sim_p1.rrd", rid,
                           truth_label=f"truth from the {cfg.stack} autopilots' reports")
        from mav_sat.viz import merge_recordings

        merge_recordings([p for p in rec_parts if p.exists()] + [work / "rrd" / "zz_sim_p1.rrd"], cfg.record)
    logs_merged: dict[str, Any] | None = None
    if kept and cfg.record:
        logs_merged = _merge_flight_logs(cfg.record, kept)
    ws = (world.last_json() if world is not None else None) or {}
    done = _truth_episodes(truth)
    by_ep = {d["episode"]: d["F"] for d in done}
    per_episode: list[dict[str, Any]] = [{"episode": e, "sitl_f": by_ep.get(e), "sim_f": float(sim_f[e])}
                                         for e in range(n_ep)]
    flown = [r for r in per_episode if r["sitl_f"] is not None]
    flight_mean = float(np.mean([r["sitl_f"] for r in flown])) if flown else None
    sim_flown = float(np.mean([r["sim_f"] for r in flown])) if flown else None
    ctl = [c.last_json() for c in ctls]
    outside = ws.get("outside_area_samples")
    return {
        "vehicles": n, "policy": str(cfg.policy), "autopilot": cfg.stack, "speed_factor": cfg.speed_factor,
        "instances": instances, "autopilot_params": params, "vehicle_params": per_vehicle,
        "homes_xy": [list(h) for h in homes_xy], "alt_layer_m": cfg.alt_layer_m,
        "faults": cfg.faults.__dict__, "episodes": n_ep, "episodes_flown": len(flown),
        "sitl_mean_f": flight_mean, "sim_mean_f": float(np.mean(sim_f)), "sim_mean_f_flown": sim_flown,
        "ratio": (flight_mean / sim_flown) if flight_mean is not None and sim_flown else None,
        "per_episode": per_episode,
        "outside_area_samples": None if outside is None else int(sum(outside)),
        "outside_area_samples_per_vehicle": outside, "outside_area_max_m": ws.get("outside_area_max_m"),
        "min_separation_m": ws.get("min_separation_m"), "handler_exceptions": ws.get("handler_exceptions"),
        "arrival_error_m": [(s or {}).get("arrival_error_m") for s in ctl],
        "late_arrivals": [(s or {}).get("late_arrivals") for s in ctl],
        "resnaps": [(s or {}).get("resnaps") for s in ctl],
        "scan_waits_timed_out": [(s or {}).get("scan_waits_timed_out") for s in ctl],
        "report_waits_timed_out": [(s or {}).get("report_waits_timed_out") for s in ctl],
        "mean_decision_lag_ms": [(s or {}).get("mean_decision_lag_ms") for s in ctl],
        "flight_logs": {a: str(p) for a, p in kept.items()}, "flight_logs_merged": logs_merged,
        "world": ws, "controllers": ctl, "exit_codes": codes, "stalled": stalled, "note": note,
        "wall_time_s": round(wall, 2), "load_start": load_start, "load_end": _load(), "workdir": str(work),
        "killed_after_wall_s": None if killed_at is None else round(killed_at - wall0, 2),
        "final": [v.get("final") for v in ws.get("vehicles", [])],
    }
