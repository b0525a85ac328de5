"""Benchmark: 4 vehicles plus the world at speed-up 50 (or more) on one core.

Starts ``python -m mav_sat.sitl`` (single-threaded: one core; ``--pin`` pins it to the first CPU),
flies every vehicle from pymavlink clients in this process: GUIDED or OFFBOARD,
arm, take off to the flight altitude over the agent start, then a random lattice move
(1 or 3 m along x or y) every simulated second during episodes and back to the start
between them, so the world runs its episode protocol, ranging, swarm and scoring. At the
end it prints the real-time factor achieved (simulated seconds per wall second) against the
one requested, the sitl's CPU use (and so the speed-up one free core would allow), the
machine's load, and the episodes scored.

    .venv/bin/python tools/bench_sitl.py --speedup 50 --duration-s 300

Writes results/bench_sitl.json and .md (mav_sat.experiments.harness.provenance).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time
from typing import Any

import numpy as np

from mav_sat._util.cli_options import RawDescriptionHelpFormatter
from mav_sat.errors import ExitCode
from mav_sat.experiments.harness import provenance
from mav_sat.sitl.testing import MavClient, SitlProcess

START_XY = (25.0, 25.0)  # the scenario's agent start = every home (sitl default)
FLIGHT_ALT_M = 10.0  # the sitl's --flight-alt-m default
ALT_LAYER_M = 2.0  # vehicle i is ready at FLIGHT_ALT_M + i * ALT_LAYER_M
AREA = 50.0


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", type=int, default=4, help="number of sitl vehicles")
    ap.add_argument("--speedup", type=float, default=50.0,
                    help="requested speed-up, simulated s per wall s (0: as fast as possible)")
    ap.add_argument("--duration-s", type=float, default=300.0, help="simulated seconds to run")
    ap.add_argument("--persona", choices=("px4", "ardupilot"), default="ardupilot",
                    help="the fake autopilot's persona every vehicle imitates")
    ap.add_argument("--seed", type=int, default=7, help="seed of the sitl's sampled episodes")
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line")
    ap.add_argument("--sitl-log", default=None, help="file for the sitl's log output (default: none)")
    ap.add_argument("--pin", action="store_true",
                    help="pin the sitl to the first CPU and this client to the others (on a busy host the "
                    "sitl then competes for that one core)")
    provenance.add_result_options(ap)
    return ap


def _figures(args: argparse.Namespace, summary: dict[str, Any], cpu_s: float) -> tuple[dict[str, Any], list[str]]:
    """The stored figures and the printed lines, from the sitl's JSON summary and its CPU time."""
    wall = summary["wall_time_s"]
    result = {
        "load_average_1min": round(os.getloadavg()[0], 2),
        "vehicles": args.vehicles, "autopilot": args.persona,
        "speedup_requested": args.speedup, "speedup_achieved": summary["speedup_achieved"],
        "ratio_achieved_to_requested": (round(summary["speedup_achieved"] / args.speedup, 4)
                                        if args.speedup > 0 else None),
        "sim_time_s": summary["sim_time_s"], "wall_time_s": wall,
        "sitl_cpu_s": round(cpu_s, 3), "sitl_cpu_fraction_of_one_core": round(cpu_s / wall, 3) if wall else None,
        # what one dedicated core would give: simulated seconds per second of the sitl's CPU time
        "sim_s_per_cpu_s": round(summary["sim_time_s"] / cpu_s, 1) if cpu_s > 0 else None,
        "episodes_scored": summary["episodes_done"],
        "episode_F": [e["F"] for e in summary["episodes"]],
        "datagrams_sent": sum(v["tx_datagrams"] for v in summary["links"].values()),
    }
    lines = [f"sitl benchmark: {args.vehicles} {args.persona} vehicles + world, requested x{args.speedup:g}",
             f"achieved real-time factor: x{result['speedup_achieved']} "
             f"(ratio to requested: {result['ratio_achieved_to_requested']})",
             f"simulated {result['sim_time_s']} s in {wall} s wall; sitl CPU {result['sitl_cpu_s']} s "
             f"= {result['sitl_cpu_fraction_of_one_core']} of one core; "
             f"{result['sim_s_per_cpu_s']} simulated s per CPU s (the speed-up one free core allows)",
             f"machine load average (1 min): {result['load_average_1min']} on {os.cpu_count()} CPUs",
             f"episodes scored: {result['episodes_scored']} (F = {result['episode_F']}); "
             f"datagrams sent: {result['datagrams_sent']}"]
    return result, lines


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    run = provenance.start_cli("bench_sitl", args, argv)

    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    before = resource.getrusage(resource.RUSAGE_CHILDREN)  # the sitl is our only child
    # every EKF origin at its home (the clients' local setpoints are relative to it) and each agent
    # in its own readiness layer (flight altitude + i * ALT_LAYER_M): else the world never finds
    # the team ready and no episode starts
    sitl = SitlProcess(["--vehicles", str(args.vehicles), "--persona", args.persona,
                        "--speedup", str(args.speedup), "--duration-s", str(args.duration_s),
                        "--episodes", "100", "--seed", str(args.seed), "--ekf-origin-east-m", "0",
                        "--ekf-origin-north-m", "0", "--alt-layer-m", str(ALT_LAYER_M)], log_path=args.sitl_log)
    if args.pin and len(cpus) > 1:  # the sitl is single-threaded anyway; pinning only isolates it
        os.sched_setaffinity(sitl.pid, {cpus[0]})
        os.sched_setaffinity(0, set(cpus[1:]))
    rng = np.random.default_rng(args.seed)
    clients = [MavClient(sitl.ports.offboard_base + i) for i in range(args.vehicles)]
    try:
        fly(clients, args, rng, sitl)
    finally:
        for c in clients:
            c.close()
        code, out = sitl.wait(timeout_s=args.duration_s / max(args.speedup, 1.0) * 3 + 30)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if code != 0 or not out.strip():
        print(f"bench_sitl: the sitl failed (exit code {code})", file=sys.stderr)
        return int(ExitCode.INCOMPLETE)
    summary = json.loads(out.strip().splitlines()[-1])
    cpu_s = (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)
    result, lines = _figures(args, summary, cpu_s)
    if args.json:
        print(json.dumps(result))
    else:
        print("\n  ".join(lines))
    config = {k: getattr(args, k) for k in ("vehicles", "speedup", "duration_s", "persona", "seed", "pin")}
    path = provenance.write_result(run, result, lines, args.results, config)
    print(f"-> {path}", file=sys.stderr if args.json else sys.stdout)
    return 0


def fly(clients: list[MavClient], args: argparse.Namespace, rng: np.random.Generator, sitl: SitlProcess) -> None:
    """Take every vehicle up over the start, then move on the lattice until the sitl ends."""
    px4 = args.persona == "px4"
    for i, c in enumerate(clients):
        sysid = i + 1
        c.wait("HEARTBEAT", timeout_s=10, sysid=sysid)
        c.request_streams(sysid)  # nothing but HEARTBEAT comes unasked (as from ArduPilot)
        if px4:
            c.command(sysid, 400, 1)
            c.command(sysid, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan)
        else:
            c.command(sysid, 176, 1, 4)
            c.command(sysid, 400, 1)
            c.command(sysid, 22, 0, 0, 0, 0, 0, 0, 10)
    target = [list(START_XY) for _ in clients]
    in_episode = False
    last_move_s = [0.0] * len(clients)
    last_stream = 0.0
    offboard_on = False
    while sitl.alive():
        for i, c in enumerate(clients):
            m = c.conn.recv_match(blocking=False)
            while m is not None:
                t = m.get_type()
                if t == "NAMED_VALUE_INT" and m.get_srcComponent() == 191:
                    if m.name == "EP_START":
                        in_episode = True
                    elif m.name == "EP_END" and in_episode:
                        in_episode = False
                        for tg in target:
                            tg[:] = START_XY
                elif t == "LOCAL_POSITION_NED" and m.get_srcSystem() == i + 1 and in_episode:
                    now_s = m.time_boot_ms / 1000.0
                    if now_s - last_move_s[i] >= 1.0:
                        last_move_s[i] = now_s
                        step = [1.0, 3.0][int(rng.integers(2))] * (1 if rng.random() < 0.5 else -1)
                        axis = int(rng.integers(2))
                        target[i][axis] = min(max(target[i][axis] + step, 0.0), AREA)
                        send(c, i + 1, target[i])
                m = c.conn.recv_match(blocking=False)
        now = time.monotonic()
        if now - last_stream >= 0.05:  # 20 Hz wall clock, like mavsdk's offboard stream
            last_stream = now
            for i, c in enumerate(clients):
                send(c, i + 1, target[i])
            if not offboard_on:
                offboard_on = True
                for i, c in enumerate(clients):
                    if px4:
                        c.mav.command_long_send(i + 1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0)
        time.sleep(0.002)


def send(c: MavClient, sysid: int, xy: list[float]) -> None:
    north, east = xy[1] - START_XY[1], xy[0] - START_XY[0]
    down = -(FLIGHT_ALT_M + (sysid - 1) * ALT_LAYER_M)
    c.mav.set_position_target_local_ned_send(0, sysid, 1, 1, 0x0DF8, north, east, down, 0, 0, 0, 0, 0, 0, 0, 0)

