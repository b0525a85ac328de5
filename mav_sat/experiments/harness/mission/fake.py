"""The mission runner: the sitl plus N controller processes, episodes flown, ground truth
scored against the learning simulator.

``run_mission(MissionConfig(...))`` starts ``python -m mav_sat.sitl`` and one ``mav-sat fly``
process per vehicle (each its own process, as on real companion computers), waits for every
episode to be flown (bounded), stops everything it started (by PID: SIGTERM, a bounded
wait, SIGKILL), and returns the sitl's ground-truth F per episode beside the simulator's
F for the same episodes and policy (``mav_sat.learning.training.evaluate_policy``). The episodes are
written to an episodes file that both sides read, so they are the same by construction.

Safety figures come from the sitl, not from the code they check: ``outside_area_samples`` is
the number of physics ticks (summed over vehicles) a vehicle's TRUE position was outside the
area, ``handler_exceptions`` the exceptions the sitl raised while handling a message (a bug of
the fake); both are None when the sitl left no summary. ``setpoints_outside_fence`` is the
controllers' own count of setpoints their last gate refused, kept for comparison. A mission
whose ground truth stops growing for ``STALL_S`` of wall time (the world waits for a vehicle
that will never be ready) ends early with ``stalled`` true.

Faults (``--faults``): ``noise=SIGMA_M`` (range noise), ``loss=P`` and ``delay_ms=D`` (on
every vehicle's offboard, ranging and swarm links, simulated ms), ``dup=P``, ``corrupt=P``,
``dropout=P`` (missed returns), ``false=P`` (false returns per sector),
``kill=AGENT@EPISODE`` (SIGKILL that controller mid-episode, restart it shortly after). The
restarted controller never takes its airborne vehicle back by itself (the autopilot left
OFFBOARD / GUIDED when the setpoints stopped): the runner then plays the operator and hands it
back, switching it to OFFBOARD / GUIDED on the sitl's ground-station link once the controller
says it waits for that (:func:`_hand_back`); ``restarted`` records whether it did.

The runner also gives the go: every controller it starts gets ``--arm`` (the sitl's team
command carries no arm order).

Imports: the standard library, numpy and ``mav_sat`` (never ``sitl``: it is a process here).
"""

from __future__ import annotations

import logging
import math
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
    parse_faults,
)

log = logging.getLogger(__name__)

#: The sitl's default --area-origin (mav_sat.sitl.config.SitlConfig.area_origin; not imported: the sitl is
#: a process here).
SITL_AREA_ORIGIN = "47.397742,8.545594,488.0"

__all__ = ["MissionConfig", "Faults", "parse_faults", "run_mission"]

#: Wall seconds without a new ground-truth line after which a mission counts as stalled (the
#: world waits for every vehicle to be ready; one that will never be, e.g. dropped out of
#: offboard, would hold the mission until its deadline).
STALL_S = 300.0


@dataclass(frozen=True)
class MissionConfig:
    """One mission.

    Attributes:
        vehicles: number of vehicles N (the policy's team size).
        policy: policy file.
        episodes: number of episodes sampled from ``seed`` (or None with ``episodes_file``).
        seed: seed of the sampled episodes.
        episodes_file: episodes file instead.
        speedup: sitl speed-up (simulated s per wall s).
        autopilot: sitl persona, px4 or ardupilot.
        backend: controllers' link backend, pymavlink or mavsdk.
        faults: injected faults.
        port_base: first of a block of 50 UDP ports used by this mission (0: PX4 defaults).
        signing_key: key file for the sitl and the controllers (MAVLink 2 signing).
        controller_signing_key: key file for the controllers only (default: signing_key);
            a different one makes them refuse to fly.
        workdir: where logs, truth and the episodes file go (default: a temporary folder).
        extra_fly_args: more ``mav-sat fly`` arguments for every controller.
        extra_sitl_args: more ``python -m mav_sat.sitl`` arguments.
        horizontal_separation_m: the team's horizontal separation, given to the sitl's world
            and to every controller (None: both defaults, which agree; 0: off).
    """

    vehicles: int
    policy: str
    episodes: int | None = 5
    seed: int | None = 12345
    episodes_file: str | None = None
    speedup: float = 5.0
    autopilot: str = "px4"
    backend: str = "pymavlink"
    faults: Faults = field(default_factory=Faults)
    port_base: int = 0
    signing_key: str = ""
    controller_signing_key: str | None = None
    workdir: str | None = None
    extra_fly_args: tuple[str, ...] = ()
    extra_sitl_args: tuple[str, ...] = ()
    controller_prefix: tuple[str, ...] = ()
    """A command each controller is started through, which execs it (its PID stays the
    controller's): e.g. ``taskset -c 1`` to hold every controller to one shared core
    (tools/bench_load.py); ``{agent}`` in it becomes the agent's index."""
    horizontal_separation_m: float | None = None
    record: str | None = None
    """Rerun recording to write (``.rrd``): the sitl's ground truth, every controller's beliefs,
    and the simulator and P1 on the same episodes, merged into one recording."""


def _ports(base: int, n: int) -> dict[str, int]:
    if base == 0:
        return {"offboard": 14540, "autopilot": 14580, "gcs": 14550, "gcs_local": 18570, "hub": 14699,
                "swarm": 14700}
    if n > 10:
        raise ValueError("--port-base layouts hold at most 10 vehicles; use the PX4 defaults (0)")
    return {"offboard": base, "autopilot": base + 10, "gcs": base + 20, "gcs_local": base + 21,
            "hub": base + 29, "swarm": base + 30}


def _sitl_scenario_args(sc: Any, paper: Any) -> list[str]:
    """The sitl's scenario options where the policy's scenario is not the paper's (area, horizon, ...),
    so the world scores the scenario the controllers fly (the targets come from the episodes file)."""
    out: list[str] = []
    for k in ("area_x_m", "area_y_m", "dt_s", "horizon_steps", "detection_radius_m", "target_speed_m_s"):
        if getattr(sc, k) != getattr(paper, k):
            out += ["--" + k.replace("_", "-"), str(getattr(sc, k))]
    return out


#: The operator's hand-back waits at most this long (wall s) for the restarted controller.
HAND_BACK_WAIT_S = 120.0


def _hand_back(log_path: Path, offset: int, gcs_port: int, sysid: int, autopilot: str, signing_key: str,
               ctl: _Proc) -> bool:
    """The operator's hand-back after a restart: once the controller's log (from ``offset`` on)
    says it waits for the operator, switch vehicle ``sysid`` to OFFBOARD (PX4) / GUIDED
    (ArduPilot) with DO_SET_MODE on the sitl's ground-station link (``gcs_port``), until the
    controller says it was handed over. Bounded (``HAND_BACK_WAIT_S``); returns whether it was."""
    from mav_sat._util.signing import load_signing_key
    from mav_sat.onboard.link.pymavlink_link import mavlink2_connection

    def said(text: str) -> bool:
        try:
            with open(log_path, errors="replace") as fh:
                fh.seek(offset)
                return text in fh.read()
        except OSError:
            return False

    deadline = time.monotonic() + HAND_BACK_WAIT_S
    while time.monotonic() < deadline and ctl.alive() and not said("waiting for the operator"):
        if said("handed over by the operator"):  # still in OFFBOARD / GUIDED when it came back
            return True
        time.sleep(0.1)
    if not said("waiting for the operator"):
        return said("handed over by the operator")
    key = load_signing_key(signing_key) if signing_key else None
    gcs = mavlink2_connection(f"udpin:127.0.0.1:{gcs_port}", 245, 190, key, autoreconnect=False)
    try:
        mode = (1, 4, 0) if autopilot == "ardupilot" else (1, 6, 0)  # GUIDED / PX4 main mode OFFBOARD
        while time.monotonic() < deadline and ctl.alive() and not said("handed over by the operator"):
            if gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) is not None:  # the sitl's address
                gcs.mav.command_long_send(sysid, 1, 176, 0, *mode, 0, 0, 0, 0)
            time.sleep(0.5)
    finally:
        gcs.close()
    return said("handed over by the operator")


def run_mission(cfg: MissionConfig) -> dict[str, Any]:
    """Fly the mission; returns the result (see module docstring)."""
    from mav_sat.learning.episodes import resolve_episodes, save_episodes_file
    from mav_sat.learning.scenario import Scenario
    from mav_sat.learning.training import evaluate_policy
    from mav_sat.policy import PolicyError, load_policy

    if cfg.autopilot not in ("px4", "ardupilot"):
        raise ValueError(f"--autopilot must be px4 or ardupilot, got {cfg.autopilot!r}")
    if not (cfg.speedup > 0 and math.isfinite(cfg.speedup)):
        raise ValueError(f"--speedup must be > 0, got {cfg.speedup}")
    policy = load_policy(cfg.policy)
    sc = policy.scenario
    if sc.n_agents != cfg.vehicles:
        raise PolicyError(f"policy file {cfg.policy} was trained for another scenario (policy != expected: "
                          f"n_agents: {sc.n_agents} != {cfg.vehicles})")
    episodes = resolve_episodes(sc, cfg.episodes, cfg.seed, cfg.episodes_file)
    sim_f = evaluate_policy(policy, episodes)
    work = Path(cfg.workdir or tempfile.mkdtemp(prefix="mav_sat_mission_")).resolve()
    work.mkdir(parents=True, exist_ok=True)
    ep_file = work / "episodes.json"
    save_episodes_file(ep_file, episodes)
    truth = work / "truth.jsonl"
    p = _ports(cfg.port_base, cfg.vehicles)
    sitl_cmd = [sys.executable, "-m", "mav_sat.sitl", "--vehicles", str(cfg.vehicles), "--persona", cfg.autopilot,
                "--speedup", str(cfg.speedup), "--episodes-file", str(ep_file), "--truth", str(truth),
                "--targets", str(sc.n_targets), "--json", *_sitl_scenario_args(sc, Scenario()),
                "--offboard-port-base", str(p["offboard"]), "--autopilot-port-base", str(p["autopilot"]),
                "--gcs-port", str(p["gcs"]), "--gcs-local-port", str(p["gcs_local"]),
                "--swarm-hub-port", str(p["hub"]), "--swarm-port-base", str(p["swarm"]),
                *cfg.faults.sitl_args(), *cfg.extra_sitl_args]
    if cfg.signing_key:
        sitl_cmd += ["--signing-key", str(Path(cfg.signing_key).resolve())]
    sep_args: list[str] = []
    if cfg.horizontal_separation_m is not None:  # the world's start slots and the controllers' guard agree
        sep_args = ["--horizontal-separation-m", repr(float(cfg.horizontal_separation_m))]
        sitl_cmd += sep_args
    ctl_key = cfg.signing_key if cfg.controller_signing_key is None else cfg.controller_signing_key
    ctl_key = str(Path(ctl_key).resolve()) if ctl_key else ""
    policy_path = str(Path(cfg.policy).resolve())

    rec_parts: list[Path] = []
    rec_args: dict[str, list[str]] = {}
    rid = ""
    if cfg.record:
        from mav_sat.viz import RecordingOptions

        # Each process saves its own part under one recording id; the runner merges them. The
        # runner sends the only layout (flight + simulator + P1), so no part carries one.
        parts_dir = work / "rrd"
        base = RecordingOptions(save_path=Path(cfg.record), headless=True, blueprint=False)
        sitl_part = base.for_part("sitl", parts_dir)
        rid = sitl_part.recording_id or ""
        base = RecordingOptions(save_path=Path(cfg.record), headless=True, recording_id=rid, blueprint=False)
        sitl_cmd += sitl_part.cli_args()
        rec_parts = [parts_dir / "sitl.rrd"]
        for i in range(cfg.vehicles):
            rec_args[f"uav_{i}"] = base.for_part(f"uav_{i}", parts_dir).cli_args()
            rec_parts.append(parts_dir / f"uav_{i}.rrd")

    # a team places the area at one geodetic corner: the sitl's (its default unless overridden)
    origin_args: list[str] = []
    if "--area-origin" not in cfg.extra_fly_args:
        sitl_args = list(cfg.extra_sitl_args)
        origin = (sitl_args[sitl_args.index("--area-origin") + 1] if "--area-origin" in sitl_args[:-1]
                  else SITL_AREA_ORIGIN)
        origin_args = ["--area-origin", origin]

    def fly_cmd(i: int) -> list[str]:
        c = [sys.executable, "-m", "mav_sat.cli", "-v", "fly", "--policy", policy_path, "--agent", str(i),
             "--backend", cfg.backend, "--flavour", cfg.autopilot, "--vehicles", str(cfg.vehicles),
             "--targets", str(sc.n_targets), "--offboard-port-base", str(p["offboard"]),
             "--swarm-port-base", str(p["swarm"]), "--json", *origin_args,
             "--arm",  # the runner is the operator: it gives the go (the sitl's team command carries none)
             *sep_args, *cfg.extra_fly_args]
        if ctl_key:
            c += ["--signing-key", ctl_key]
        return c + rec_args.get(f"uav_{i}", [])

    n_ep = len(episodes)
    # A bound that only stops a hung mission (the loop ends when the episodes are flown): three
    # times an episode's wall time at the requested speed-up, which a busy host may not reach.
    t_ep_wall = (sc.horizon_steps * sc.dt_s + 15.0) / cfg.speedup + 5.0
    deadline = time.monotonic() + 60.0 + 3.0 * n_ep * t_ep_wall
    stalled = False
    procs: list[_Proc] = []
    ctls: list[_Proc] = []
    restarted: list[dict[str, Any]] = []
    wall0 = time.monotonic()
    sitl = _Proc("sitl", sitl_cmd, work / "sitl.out", work / "sitl.log")
    procs.append(sitl)
    try:
        # running (its truth header is written once its sockets are bound and its loop starts) or
        # gone, however slowly a busy host starts the process: a bounded wait, not a fixed sleep
        up_deadline = time.monotonic() + 120.0
        while sitl.alive() and time.monotonic() < up_deadline and not _truth_started(truth):
            time.sleep(0.05)
        if not sitl.alive():  # e.g. a port already taken: say so instead of waiting for nothing
            sitl.stop()
            tail = (work / "sitl.log").read_text(errors="replace")[-800:]
            raise RuntimeError(f"the sitl exited at once (code {sitl.proc.returncode}): {tail}")
        for i in range(cfg.vehicles):
            c = _Proc(f"fly{i}", fly_cmd(i), work / f"fly{i}.out", work / f"fly{i}.log",
                      prefix=[a.replace("{agent}", str(i)) for a in cfg.controller_prefix] or None)
            ctls.append(c)
            procs.append(c)
        killed = False
        truth_size, grew_at = -1, time.monotonic()
        while time.monotonic() < deadline:
            done = _truth_episodes(truth)
            if len(done) >= n_ep:
                break
            if not sitl.alive():
                break
            size = truth.stat().st_size if truth.exists() else 0
            if size != truth_size:
                truth_size, grew_at = size, time.monotonic()
            elif time.monotonic() - grew_at > STALL_S:  # e.g. a vehicle left offboard: never ready
                stalled = True
                log.warning("the mission stalled: no ground truth for %.0f s after %d episode(s)", STALL_S,
                            len(done))
                break
            if cfg.faults.kill is not None and not killed:
                agent, ep = cfg.faults.kill
                cur = _truth_current_episode(truth)
                if cur is not None and cur[0] == ep and cur[1] >= sc.horizon_steps // 3:
                    log.info("killing controller %d in episode %d step %d", agent, *cur)
                    ctls[agent].stop(signal.SIGKILL)
                    log_at = (work / f"fly{agent}.log").stat().st_size
                    restarted.append({"agent": agent, "killed_in": list(cur),
                                      "summary_before": None, "handed_back": False})
                    time.sleep(min(2.0, 3.0 / cfg.speedup + 0.3))
                    c = _Proc(f"fly{agent}b", fly_cmd(agent), work / f"fly{agent}b.out", work / f"fly{agent}.log")
                    ctls[agent] = c
                    procs.append(c)
                    killed = True
                    waited = time.monotonic()
                    restarted[-1]["handed_back"] = _hand_back(work / f"fly{agent}.log", log_at, p["gcs"], agent + 1,
                                                              cfg.autopilot, cfg.signing_key, c)
                    # the hang bound does not count the wait for the restarted controller (its start
                    # on a busy host) and the operator's switch
                    deadline += time.monotonic() - waited
                    grew_at = time.monotonic()
            if any(not c.alive() for c in ctls):
                log.warning("a controller exited before the mission was done: %s",
                            [c.name for c in ctls if not c.alive()])
                break
            time.sleep(0.2)
        # the controllers land and exit by themselves after the sitl's "all done"
        land_deadline = time.monotonic() + 3.0 * (30.0 / cfg.speedup + 15.0)
        while time.monotonic() < land_deadline and any(c.alive() for c in ctls):
            time.sleep(0.1)
    finally:
        codes = {}
        for c in reversed(procs):
            codes[c.name] = c.stop(signal.SIGTERM, 15.0)
    wall = time.monotonic() - wall0
    if rec_parts and cfg.record:
        _record_sim_and_p1(cfg, policy, episodes, truth, work / "rrd" / "zz_sim_p1.rrd", rid)
        from mav_sat.viz import merge_recordings

        merge_recordings([p for p in rec_parts if p.exists()] + [work / "rrd" / "zz_sim_p1.rrd"], cfg.record)
    sitl_summary = sitl.last_json() or {}
    done = _truth_episodes(truth)
    by_ep = {d["episode"]: d["F"] for d in done}
    per_episode: list[dict[str, Any]] = [{"episode": e, "sitl_f": by_ep.get(e), "sim_f": float(sim_f[e])}
                                         for e in range(n_ep)]
    flown = [r for r in per_episode if r["sitl_f"] is not None]
    sitl_mean = float(np.mean([r["sitl_f"] for r in flown])) if flown else None
    sim_mean_flown = float(np.mean([r["sim_f"] for r in flown])) if flown else None
    ctl_summaries = [c.last_json() for c in ctls]
    # the controllers' own count of setpoints their last gate refused (zero by construction)
    outside = sum((s or {}).get("setpoints_outside_fence", 0) for s in ctl_summaries)
    # the sitl's truth: physics ticks a vehicle was outside the area, and exceptions raised while
    # it handled a message (None when the sitl left no summary: a crash, not a zero)
    outside_per_vehicle = sitl_summary.get("outside_area_samples")
    handler_exceptions = sitl_summary.get("handler_exceptions")
    rejected: dict[str, int] = {}
    for v in sitl_summary.get("vehicles", []):
        for k, n in v.get("rejected", {}).items():
            rejected[k] = rejected.get(k, 0) + n
    return {
        "vehicles": cfg.vehicles, "policy": str(cfg.policy), "autopilot": cfg.autopilot,
        "backend": cfg.backend, "speedup": cfg.speedup, "faults": cfg.faults.__dict__,
        "episodes": n_ep, "episodes_flown": len(flown),
        "sitl_mean_f": sitl_mean, "sim_mean_f": float(np.mean(sim_f)),
        "sim_mean_f_flown": sim_mean_flown,
        "ratio": (sitl_mean / sim_mean_flown) if sitl_mean is not None and sim_mean_flown else None,
        "per_episode": per_episode,
        "outside_area_samples": None if outside_per_vehicle is None else int(sum(outside_per_vehicle)),
        "outside_area_samples_per_vehicle": outside_per_vehicle,
        "outside_area_max_m": sitl_summary.get("outside_area_max_m"),
        # the sitl's truth: the smallest horizontal distance between two airborne vehicles in the episodes
        "min_horizontal_m": sitl_summary.get("min_horizontal_m"),
        "min_horizontal_at": sitl_summary.get("min_horizontal_at"),
        "min_horizontal_by_state_m": sitl_summary.get("min_horizontal_by_state_m"),
        "handler_exceptions": handler_exceptions,
        "setpoints_outside_fence": outside,
        "sitl_rejected": rejected, "sitl_signature_rejected": sitl_summary.get("signature_rejected"),
        "sitl_vehicles": sitl_summary.get("vehicles"),
        "controllers": ctl_summaries, "restarted": restarted, "exit_codes": codes,
        "stalled": stalled, "wall_time_s": round(wall, 2), "workdir": str(work),
    }
