"""The 4-vehicle mission beside busy processes and on a small board's CPU budget: decision
lateness, setpoint gaps, offboard losses and F / simulator F at each load.

    python tools/bench_load.py                       # fake autopilot, busy 0,2,4, budgets none,core,quota
    python tools/bench_load.py --firmware px4-sih --busy 0,4 --budget core --instance-base 31

For each budget and each number of busy processes, one mission (``mav-sat mission``'s
``run_mission`` / ``run_firmware_mission``) flies the same episodes (the paper's Fig. 3 episode
and ``--seeded`` seeded ones) while ``--busy`` processes spin beside it (``while True: pass``,
started by this tool, each in its own session, stopped by its own process group). Budgets:

* ``none``: the controllers run where the scheduler puts them;
* ``core``: every controller ``taskset`` onto one shared core (the last one);
* ``quota``: each controller in its own cgroup (v1 ``cpu`` controller) with a CFS quota of
  ``--quota`` of a core (0.25: a quarter), made and removed by this tool (needs root).

Per case, from the controllers' own summaries (``timing``, :mod:`mav_sat.onboard.controller.timing`):
decision lateness ``late_s`` (its setpoint after its scheduled ``t_k``, autopilot s) p50 / p99 over
every decision of every controller, the largest gap between two setpoints as sent (wall s), loop
pauses of 0.5 s or more and what they were made of (CPU, waiting for a core, other), offboard
losses (a controller that ended on a flight mode it did not command), the controllers' CPU per
simulated second (what one needs at 1x), and F / simulator F, also as a ratio to the reference
case (the first: no busy process, no budget) measured in the same run. ``/proc/loadavg`` is
noted at the start and end of every case: the host is shared, and other work counts too.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from mav_sat.experiments.harness import provenance

CGROUP_CPU = Path("/sys/fs/cgroup/cpu")
BUDGETS = ("none", "core", "quota")
#: How each controller is started, by ``--priority``: as is, niced up, or real-time FIFO.
PRIORITIES = {"none": (), "nice": ("nice", "-n", "-10"), "fifo": ("chrt", "-f", "10")}


def loadavg() -> str:
    try:
        return Path("/proc/loadavg").read_text().strip()
    except OSError:
        return " ".join(f"{x:.2f}" for x in os.getloadavg())


class Busy:
    """``n`` spinning processes, each its own session (process group = its PID)."""

    def __init__(self, n: int) -> None:
        self.procs = [subprocess.Popen([sys.executable, "-c", "while True: pass"], start_new_session=True,
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) for _ in range(n)]

    def stop(self) -> None:
        for p in self.procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in self.procs:
            try:
                p.wait(5)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(5)


class Quota:
    """One cgroup per agent with a CFS quota of ``fraction`` of a core, removed by :meth:`close`."""

    def __init__(self, fraction: float, agents: int, period_us: int = 100_000, realtime: bool = False) -> None:
        if not (CGROUP_CPU / "cgroup.procs").exists() or not os.access(CGROUP_CPU, os.W_OK):
            raise SystemExit(f"bench_load: --budget quota needs a writable cgroup v1 cpu controller at {CGROUP_CPU} "
                             "(root); use --budget core")
        self.dirs = []
        for i in range(agents):
            d = CGROUP_CPU / f"mav_sat_bench_load_{os.getpid()}_{i}"
            d.mkdir(exist_ok=True)
            self.dirs.append(d)
            (d / "cpu.cfs_period_us").write_text(str(period_us))
            (d / "cpu.cfs_quota_us").write_text(str(int(round(fraction * period_us))))
            if realtime:  # a real-time (fifo) controller runs on the group's real-time budget: the same fraction
                try:
                    (d / "cpu.rt_period_us").write_text(str(period_us))
                    (d / "cpu.rt_runtime_us").write_text(str(int(round(fraction * period_us))))
                except OSError as exc:  # e.g. 4 x 0.25 is more than the 0.95 Linux leaves real-time tasks
                    self.close()
                    raise SystemExit(f"bench_load: cannot give cgroup {d.name} {fraction:g} of a core of real-time "
                                     f"time ({exc}); the groups' sum must stay under kernel.sched_rt_runtime_us / "
                                     "kernel.sched_rt_period_us") from None
        base = str(CGROUP_CPU / f"mav_sat_bench_load_{os.getpid()}_")
        # sh puts itself in the agent's cgroup, then execs the controller (its PID stays the controller's)
        self.prefix = ("sh", "-c", f'echo $$ > {base}"$0"/cgroup.procs && exec "$@"', "{agent}")

    def throttled_s(self) -> float:
        total = 0.0
        for d in self.dirs:
            for line in (d / "cpu.stat").read_text().splitlines():
                k, _, v = line.partition(" ")
                if k == "throttled_time":
                    total += int(v) / 1e9
        return total

    def close(self) -> None:
        for d in self.dirs:
            for _ in range(50):
                try:
                    d.rmdir()
                    break
                except OSError:  # a process not yet gone
                    time.sleep(0.1)


def percentile(values: list[float], q: float) -> float | None:
    from mav_sat.onboard.controller.timing import percentile as pct

    return pct(values, q)


def case_figures(res: dict[str, Any], busy: int, budget: str, priority: str) -> dict[str, Any]:
    """The figures of one mission result (``run_mission``'s or ``run_firmware_mission``'s)."""
    ctls = [c or {} for c in res.get("controllers", [])]
    timing = [c.get("timing") or {} for c in ctls]
    late = [float(r["late_s"]) for t in timing for r in (t.get("decision") or {}).get("rows", [])]
    start_late = [float(r["start_late_s"]) for t in timing for r in (t.get("decision") or {}).get("rows", [])]
    compute = [float(r["compute_ms"]) for t in timing for r in (t.get("decision") or {}).get("rows", [])]
    gaps = [float(t["setpoint_gap_max_s"]) for t in timing if t.get("setpoint_gap_max_s") is not None]
    worst = max((p for t in timing for p in t.get("loop_pauses_worst", [])), key=lambda p: p["wall_s"], default=None)
    losses = sum(1 for c in ctls if str(c.get("stopped_by", "")).startswith("mode change"))
    cpu = [float(t["process_cpu_s"]) for t in timing if t.get("process_cpu_s") is not None]
    sim_s = res.get("episodes_flown", 0) * 30.0
    steps = sum(int(c.get("steps_flown") or 0) for c in ctls)

    def r(x: float | None, d: int = 4) -> float | None:
        return None if x is None else round(x, d)

    return {
        "busy": busy, "budget": budget, "priority": priority, "episodes": res.get("episodes"),
        "episodes_flown": res.get("episodes_flown"),
        "ratio": r(res.get("ratio")), "sitl_mean_f": r(res.get("sitl_mean_f")),
        "sim_mean_f_flown": r(res.get("sim_mean_f_flown")),
        "decisions": len(late), "steps_flown": steps,
        "late_s_p50": r(percentile(late, 50)), "late_s_p99": r(percentile(late, 99)),
        "late_s_max": r(max(late, default=None)),
        "start_late_s_p99": r(percentile(start_late, 99)),
        "compute_ms_p50": r(percentile(compute, 50), 3), "compute_ms_p99": r(percentile(compute, 99), 3),
        "setpoint_gap_max_s": r(max(gaps, default=None)),
        "setpoint_gap_max_split": max(((t.get("setpoint_gap_max_s") or 0.0, t.get("setpoint_gap_max_split"),
                                        t.get("setpoint_gap_max_where")) for t in timing), default=None,
                                      key=lambda x: x[0]),
        "setpoint_gaps_over_0_5s": sum(int(t.get("setpoint_gaps_over_0_5s") or 0) for t in timing),
        "setpoint_gaps_over_1s": sum(int(t.get("setpoint_gaps_over_1s") or 0) for t in timing),
        "loop_pauses_over_0_5s": sum(int(t.get("loop_pauses_over_0_5s") or 0) for t in timing),
        "worst_loop_pause": worst,
        "runqueue_wait_s": r(sum(float(t.get("loop_runqueue_wait_s") or 0.0) for t in timing), 3),
        "offboard_losses": losses,
        "controller_cpu_s": [r(c, 2) for c in cpu],
        # the loop thread's CPU over its wall time, connect to exit: the cores one controller uses as it flies
        "controller_loop_cores": [r(float(t["loop_cpu_s"]) / float(t["loop_wall_s"]), 4) for t in timing
                                  if t.get("loop_wall_s")],
        "controller_runqueue_fraction": [r(float(t["loop_runqueue_wait_s"]) / float(t["loop_wall_s"]), 4)
                                         for t in timing if t.get("loop_wall_s")],
        # CPU per simulated second of flight (episodes only: take-off, transits and landing counted in the CPU)
        "controller_cpu_per_sim_s": r(sum(cpu) / len(cpu) / sim_s, 4) if cpu and sim_s else None,
        "exit_codes": res.get("exit_codes"), "wall_time_s": res.get("wall_time_s") or res.get("wall_s"),
        "workdir": res.get("workdir"),
    }


def run_case(args: argparse.Namespace, busy: int, budget: str, priority: str, sender: str, episodes_file: Path,
             work: Path) -> dict[str, Any]:
    extra = () if sender == "on" else ("--no-setpoint-sender",)
    prefix: tuple[str, ...] = ()
    quota = None
    if budget == "core":
        prefix = ("taskset", "-c", str(max(os.sched_getaffinity(0))))
    elif budget == "quota":
        quota = Quota(args.quota, args.vehicles, realtime=priority == "fifo")
        prefix = quota.prefix
    prefix = prefix + PRIORITIES[priority]
    load0 = loadavg()
    procs = Busy(busy)
    t0 = time.monotonic()
    try:
        if args.firmware == "px4":
            from mav_sat.experiments.harness.mission import MissionConfig, run_mission

            res = run_mission(MissionConfig(vehicles=args.vehicles, policy=str(args.policy), episodes=None, seed=None,
                                            episodes_file=str(episodes_file), speedup=args.speedup,
                                            port_base=args.port_base,
                                            workdir=str(work), controller_prefix=prefix, extra_fly_args=extra,
                                            record=str(work / "flight.rrd") if args.record else None))
        else:
            from mav_sat.experiments.harness.mission.real import FirmwareMissionConfig, run_firmware_mission

            res = run_firmware_mission(FirmwareMissionConfig(
                vehicles=args.vehicles, policy=str(args.policy), stack="px4-sih", episodes=None, seed=None,
                episodes_file=str(episodes_file), speed_factor=args.speedup, instance_base=args.instance_base,
                workdir=str(work), controller_prefix=prefix, extra_fly_args=extra,
                record=str(work / "flight.rrd") if args.record else None))
    finally:
        procs.stop()
        throttled = quota.throttled_s() if quota is not None else None
        if quota is not None:
            quota.close()
    fig = case_figures(res, busy, budget, priority)
    fig["sender"] = sender
    fig.update(loadavg_start=load0, loadavg_end=loadavg(), case_wall_s=round(time.monotonic() - t0, 1),
               quota_throttled_s=None if throttled is None else round(throttled, 2))
    return fig


def summary_lines(doc: dict[str, Any]) -> list[str]:
    f = doc["figures"]
    cfg = doc["config"]
    out = [f"{cfg['vehicles']} vehicles on {cfg['firmware']} at x{cfg['speedup']:g}, "
           f"{f['cases'][0]['episodes']} episodes "
           f"(Fig. 3 + {cfg['seeded']} seeded) per case; busy processes beside the mission; budget: none, "
           f"core (every controller taskset on one shared core), quota ({cfg['quota']:g} of a core per controller, "
           "cgroup CFS quota). Lateness: a decision's setpoint after its t_k (autopilot s); gap: between two "
           "setpoints as sent (wall s); loadavg as /proc/loadavg at the case's start (the host is shared).",
           "| sender | budget | priority | busy | F/sim F | vs ref | late p50 s | late p99 s | gap max s | gaps >= 1 s "
           "| pauses >= 0.5 s "
           "| offboard losses | ctl CPU / sim s | loadavg start |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for c in f["cases"]:
        out.append(f"| {c.get('sender', 'on')} | {c['budget']} | {c.get('priority', 'none')} | {c['busy']} "
                   f"| {c['ratio']} | {c.get('ratio_vs_reference')} | {c['late_s_p50']} "
                   f"| {c['late_s_p99']} | {c['setpoint_gap_max_s']} | {c['setpoint_gaps_over_1s']} "
                   f"| {c['loop_pauses_over_0_5s']} | {c['offboard_losses']} | {c['controller_cpu_per_sim_s']} "
                   f"| {c['loadavg_start']} |")
    for line in f.get("targets", []):
        out.append(line)
    return out


def targets(cases: list[dict[str, Any]], cores: int) -> list[str]:
    """The issue's targets, each met or missed, from the cases measured."""
    out = []
    heavy = [c for c in cases if c["busy"] >= 2 * cores - 0]  # beside the mission: load >= 2x the cores
    for c in heavy:
        ok = (c["setpoint_gap_max_s"] or 0) < 0.5 and c["offboard_losses"] == 0
        out.append(f"{'met' if ok else 'MISSED'}: setpoint gap max < 0.5 s and no offboard loss with {c['busy']} busy "
                   f"(sender {c.get('sender', 'on')}, budget {c['budget']}, priority {c.get('priority', 'none')}): "
                   f"gap {c['setpoint_gap_max_s']} s, losses {c['offboard_losses']}")
    for c in cases:
        if c["busy"] == 2 and c["ratio"] is not None:
            ok = c["ratio"] >= 0.95
            out.append(f"{'met' if ok else 'MISSED'}: F / simulator F >= 95 % with 2 busy "
                       f"(sender {c.get('sender', 'on')}, "
                       f"budget {c['budget']}, "
                       f"priority {c.get('priority', 'none')}): "
                       f"{100 * c['ratio']:.1f} %")
    return out


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--firmware", choices=("px4", "px4-sih"), default="px4",
                    help="the fake autopilot's PX4 persona, or real PX4 SIH (needs root for its network namespace)")
    ap.add_argument("--vehicles", type=int, default=4, help="team size (the shipped policy is for 4)")
    ap.add_argument("--policy", type=Path, default=None, help="policy file (default: the shipped n4_d.npz)")
    ap.add_argument("--seeded", type=int, default=5, help="seeded episodes (seed 12345) after the Fig. 3 episode")
    ap.add_argument("--speedup", type=float, default=None,
                    help="simulated s per wall s (default: 5 on the fake, 1 on PX4 SIH)")
    ap.add_argument("--busy", default="0,2,4", help="comma-separated numbers of busy processes (default: 0,2,4)")
    ap.add_argument("--budget", default="none,core,quota",
                    help="comma-separated CPU budgets of the controllers: none, core, quota (default: all)")
    ap.add_argument("--priority", default="none",
                    help="comma-separated: how the controllers run: none, nice (nice -n -10), fifo (chrt -f 10)")
    ap.add_argument("--sender", default="on",
                    help="comma-separated: the controllers' setpoint sender thread on (the default) or off "
                    "(--no-setpoint-sender: only the loop re-sends, as before)")
    ap.add_argument("--quota", type=float, default=0.25, help="budget quota: fraction of a core per controller")
    ap.add_argument("--port-base", type=int, default=46100,
                    help="fake: first of 50 UDP ports of the missions (0: PX4's defaults, which others may hold)")
    ap.add_argument("--instance-base", type=int, default=31, help="PX4 SIH: first instance number")
    ap.add_argument("--workdir", type=Path, default=None,
                    help="folder for every case's logs (default: a temporary one)")
    ap.add_argument("--record", action="store_true",
                    help="record every case (rerun .rrd in its work folder), as mav-sat demo does")
    ap.add_argument("--name", default="bench_load", help="result name: <results>/<name>.json and .md")
    ap.add_argument("--json", action="store_true", help="print the figures as one JSON line")
    provenance.add_result_options(ap)
    return ap


def _lists(ap: argparse.ArgumentParser, args: argparse.Namespace) -> tuple[list[int], list[str], list[str], list[str]]:
    """--busy, --budget, --priority and --sender as lists, checked (a bad one: ``ap.error``)."""
    busy = [int(x) for x in args.busy.split(",") if x.strip()]
    budgets = [b.strip() for b in args.budget.split(",") if b.strip()]
    priorities = [b.strip() for b in args.priority.split(",") if b.strip()]
    senders = [b.strip() for b in args.sender.split(",") if b.strip()]
    if any(x not in ("on", "off") for x in senders) or not senders:
        ap.error("--sender takes on, off")
    if any(p not in PRIORITIES for p in priorities) or not priorities:
        ap.error(f"--priority takes {', '.join(PRIORITIES)}")
    if any(b not in BUDGETS for b in budgets) or any(n < 0 for n in busy) or not busy or not budgets:
        ap.error(f"--budget takes {', '.join(BUDGETS)}; --busy non-negative integers")
    if not 0 < args.quota <= 1:
        ap.error("--quota must be in (0, 1]")
    return busy, budgets, priorities, senders


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    busy, budgets, priorities, senders = _lists(ap, args)
    if args.speedup is None:
        args.speedup = 5.0 if args.firmware == "px4" else 1.0
    run = provenance.start_cli(args.name, args, argv)

    def stop(signum: int, _frame: Any) -> None:  # the mission's, the busy processes' and the cgroups' finally run
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop)

    from mav_sat.learning.episodes import Episodes, fig3_episode, sample_episodes, save_episodes_file
    from mav_sat.policy import load_policy
    from mav_sat.shipped import shipped_policy

    if args.policy is None:
        args.policy = shipped_policy("n4_d.npz")
    sc = load_policy(args.policy).scenario
    work = Path(args.workdir or tempfile.mkdtemp(prefix="mav_sat_bench_load_")).resolve()
    work.mkdir(parents=True, exist_ok=True)
    episodes_file = work / "episodes.json"
    parts = [fig3_episode()] + ([sample_episodes(sc, args.seeded, 12345)] if args.seeded else [])
    save_episodes_file(episodes_file, Episodes.concat(parts))
    cases = []
    combos = [(snd, b, p, n) for snd in senders for b in budgets for p in priorities for n in busy]
    for snd, budget, prio, n in combos:
        print(f"bench_load: sender {snd}, budget {budget}, priority {prio}, {n} busy; loadavg {loadavg()}",
              file=sys.stderr, flush=True)
        c = run_case(args, n, budget, prio, snd, episodes_file, work / f"{snd}_{budget}_{prio}_busy{n}")
        cases.append(c)
        print(json.dumps({k: c[k] for k in ("sender", "budget", "priority", "busy", "ratio", "late_s_p50", "late_s_p99",
                                            "setpoint_gap_max_s", "setpoint_gap_max_split", "offboard_losses",
                                            "loadavg_start")}), file=sys.stderr, flush=True)
    ref = cases[0]
    for c in cases:
        c["ratio_vs_reference"] = (round(c["ratio"] / ref["ratio"], 4) if c["ratio"] is not None and ref["ratio"]
                                   else None)
    figures = {"reference": {k: ref[k] for k in ("sender", "budget", "priority", "busy")}, "cases": cases,
               "targets": targets(cases, os.cpu_count() or 1)}
    config = {"firmware": args.firmware, "vehicles": args.vehicles, "policy": str(args.policy), "seeded": args.seeded,
              "speedup": args.speedup, "busy": busy, "budgets": budgets, "priorities": priorities,
              "senders": senders, "quota": args.quota, "record": args.record}
    doc = {"figures": figures, "config": config}
    lines = summary_lines(doc)
    if args.json:
        print(json.dumps(figures))
    else:
        print("\n".join(lines))
    path = provenance.write_result(run, figures, lines, args.results, config)
    print(f"-> {path}", file=sys.stderr if args.json else sys.stdout)
    return 0

