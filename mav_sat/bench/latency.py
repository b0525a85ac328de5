"""Onboard decision latency on the controller's own code path, beside the wait designed into it.

One real controller, built by the composition root of ``mav-sat fly``
(:func:`mav_sat.commands.fly.build_controller`: configuration, the shipped policy, its links)
and ticked through its public entry point (:meth:`FlightController.step
<mav_sat.onboard.controller.loop.FlightController.step>`, one tick of the flight state machine,
as :meth:`~mav_sat.onboard.controller.loop.FlightController.run` does), flies agent 0 of the
policy on one vehicle of the fake sitl (``python -m mav_sat.sitl``, PX4 persona, a child process
on free loopback ports) with ``start = "now"``: it connects, arms, takes off, flies to the start
cell and decides every ``dt_s`` of autopilot time, on the ranging scans the sitl sends on the
vehicle's link, until ``--decisions`` decisions (after a warm-up) are flown; then it returns and
lands. No swarm link: a lone vehicle waits for no peer's reports.

Figures, per decision (milliseconds), from the controller's own timing
(:class:`~mav_sat.onboard.controller.timing.DecisionTimes`, autopilot time unless said):

    late         its setpoint went out this long after its scheduled time t_k: the sum of
    start_late   the loop coming round after t_k,
    scan_wait    the wait for the ranging scan of t_k (bounded by scan_wait_s) and
    peer_wait    the wait for the peers' reports (bounded by report_wait_s; none here);
    compute      the decision itself (wall clock): known targets -> features -> policy ->
                 lattice -> geofence -> the setpoint sent by pymavlink
    tick_cpu     thread CPU time of the whole tick that decided (pump: telemetry and the scan
                 into the tracker; the decision; the setpoint stream), measured around each
                 ``step()``; beside it the p50 of the ticks that did not decide, measured in
                 the same run, and their ratio

The sitl counts the setpoints it accepted (its JSON summary), the controller those it sent.
At ``--speedup`` above 1 the autopilot-time figures grow with it (the loop's waits are wall
time); the default 1 measures them as flown. Wall clock ``perf_counter``, GC on.

    python tools/bench_latency.py [--decisions 300] [--policy policies/n4_d.npz]

Target: p99 of the compute <= 1 ms. Writes results/bench_latency.json and .md.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance

ROOT = Path(__file__).resolve().parents[2]

#: The per-decision figures (ms), in the order they are printed.
PIECES = ("late", "start_late", "scan_wait", "peer_wait", "compute", "tick_cpu")
#: A decision-free run this long (wall s) after the controller has flown (connect, take-off,
#: the flight to the start cell at speed-up 1 take about 30 s) means the scene is broken.
STALL_WALL_S = 120.0


def _controller(policy: str, offboard_port_base: int, steps: int) -> Any:
    """The controller ``mav-sat fly`` would build for this scene."""
    from mav_sat.commands.fly import build_controller
    from mav_sat.onboard.controller import ControllerConfig

    cfg = ControllerConfig(policy=policy, agent=0, flavour="px4", offboard_port_base=offboard_port_base,
                           swarm="none", start="now", arm=True, steps=steps)
    return build_controller(cfg)


def _fly(ctl: Any) -> tuple[list[float], list[float]]:
    """Tick the controller until DONE; thread CPU (ms) of each tick that decided, and of the others
    while an episode was flown."""
    from mav_sat.onboard.controller.phase import Phase

    decided: list[float] = []
    other: list[float] = []
    last = time.monotonic()
    try:
        ctl.setup()
        while ctl.phase != Phase.DONE:
            flown, phase = ctl.stats["steps_flown"], ctl.phase
            c0 = time.thread_time_ns()
            ctl.step()
            cpu_ms = (time.thread_time_ns() - c0) / 1e6
            if ctl.stats["steps_flown"] != flown:
                decided.append(cpu_ms)
                last = time.monotonic()
            elif phase == Phase.EPISODE:
                other.append(cpu_ms)
            if time.monotonic() - last > STALL_WALL_S:
                raise RuntimeError(f"no decision for {STALL_WALL_S:.0f} s (phase {ctl.phase.value}): "
                                   "the scene is broken")
    finally:
        ctl.close()
    return decided, other


def run(decisions: int, policy_path: str, speedup: float = 1.0, seed: int = 0, warmup: int = 5) -> dict[str, Any]:
    """Fly ``warmup + decisions`` decisions of the scene; per-decision figures in ms."""
    from mav_sat.sitl.testing import SitlProcess

    with tempfile.TemporaryDirectory(prefix="bench_latency_") as tmp:
        sitl = SitlProcess(["--vehicles", "1", "--persona", "px4", "--speedup", f"{speedup:g}", "--seed", str(seed)],
                           log_path=Path(tmp) / "sitl.log")
        try:
            ctl = _controller(policy_path, sitl.ports.offboard_base, warmup + decisions)
            decided_cpu, other_cpu = _fly(ctl)
        finally:
            code, out = sitl.stop()
        summary = ctl.summary()
    lines = out.strip().splitlines()
    sitl_summary = json.loads(lines[-1]) if lines else {}
    rows = summary["timing"]["decision"]["rows"][warmup:]
    if len(rows) < decisions:
        raise RuntimeError(f"{len(rows)} of {decisions} decisions timed (after {warmup} warm-up): "
                           f"the controller ended early (exit code {summary['exit_code']})")
    pieces = {p: np.asarray([r[f"{p}_s"] * 1000.0 for r in rows]) for p in ("late", "start_late", "scan_wait",
                                                                           "peer_wait")}
    pieces["compute"] = np.asarray([r["compute_ms"] for r in rows])
    pieces["tick_cpu"] = np.asarray(decided_cpu[warmup:])
    vehicles = sitl_summary.get("vehicles") or [{}]
    return {"pieces": pieces, "other_tick_cpu_ms": np.asarray(other_cpu),
            "setpoints_received": int(vehicles[0].get("accepted_setpoints", 0)),
            "setpoints_sent": int(summary["setpoints_sent"]), "steps_flown": int(summary["steps_flown"]),
            "scan_wait_s": ctl.cfg.scan_wait_s, "report_wait_s": ctl.cfg.report_wait_s,
            "exit_code": int(summary["exit_code"]), "sitl_exit_code": code,
            "sitl_speedup_achieved": sitl_summary.get("speedup_achieved")}


def _percentiles(v: np.ndarray) -> dict[str, float]:
    return {"p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
            "max_ms": float(v.max()), "mean_ms": float(v.mean())}


def figures_and_lines(res: dict[str, Any], a: argparse.Namespace) -> tuple[dict[str, Any], list[str]]:
    """The stored figures and the printed lines of a :func:`run`."""
    figures: dict[str, Any] = {}
    lines = [f"{a.decisions} decisions of a controller built as mav-sat fly builds it (agent 0, "
             f"{Path(a.policy).name}, start now, no swarm) on the fake sitl (PX4 persona, x{a.speedup:g}), "
             f"after {a.warmup} warm-up decisions"]
    for p, v in res["pieces"].items():
        figures[p] = _percentiles(v)
        lines.append(f"{p:11s} p50 {figures[p]['p50_ms']:.3f} ms, p99 {figures[p]['p99_ms']:.3f} ms, "
                     f"max {figures[p]['max_ms']:.3f} ms")
    other = res["other_tick_cpu_ms"]
    figures["other_tick_cpu_p50_ms"] = float(np.percentile(other, 50)) if other.size else None
    if figures["other_tick_cpu_p50_ms"]:
        figures["tick_cpu_over_other_p50"] = figures["tick_cpu"]["p50_ms"] / figures["other_tick_cpu_p50_ms"]
        lines.append(f"a deciding tick's CPU p50 is {figures['tick_cpu_over_other_p50']:.1f}x that of a tick "
                     f"without a decision ({figures['other_tick_cpu_p50_ms']:.3f} ms p50, {other.size} ticks, "
                     f"same run)")
    figures["designed_wait_ms"] = {"scan": res["scan_wait_s"] * 1000.0, "reports": res["report_wait_s"] * 1000.0}
    for k in ("setpoints_received", "setpoints_sent", "steps_flown", "sitl_speedup_achieved"):
        figures[k] = res[k]
    figures["target_p99_ms"], figures["target_met"] = 1.0, figures["compute"]["p99_ms"] <= 1.0
    lines.append(f"designed wait bounds: scan {figures['designed_wait_ms']['scan']:.0f} ms, reports "
                 f"{figures['designed_wait_ms']['reports']:.0f} ms after the decision time; "
                 f"{res['setpoints_received']} setpoints received by the sitl, {res['setpoints_sent']} sent, "
                 f"{res['steps_flown']} decisions flown")
    lines.append(f"target compute p99 <= 1 ms: {'met' if figures['target_met'] else 'NOT met'}")
    return figures, lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--decisions", type=int, default=300, help="decisions timed")
    ap.add_argument("--warmup", type=int, default=5, help="decisions flown before the timed ones")
    ap.add_argument("--policy", default=None,
                    help="the policy that decides (default: policies/n4_d.npz of this repository)")
    ap.add_argument("--speedup", type=float, default=1.0,
                    help="the sitl's speed-up (above 1 the autopilot-time figures grow with it)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the sitl's episodes (the targets' paths)")
    provenance.add_result_options(ap)
    a = ap.parse_args(argv)
    a.policy = a.policy or str(ROOT / "policies" / "n4_d.npz")
    if a.decisions < 1 or a.warmup < 0:
        ap.error(f"--decisions must be >= 1 and --warmup >= 0, got {a.decisions} and {a.warmup}")
    if not a.speedup > 0:
        ap.error(f"--speedup must be > 0, got {a.speedup}")
    run_ = provenance.start_cli("bench_latency", a, argv)
    res = run(a.decisions, a.policy, a.speedup, a.seed, a.warmup)
    figures, lines = figures_and_lines(res, a)
    print("\n  ".join(lines))
    config = {"decisions": a.decisions, "policy": a.policy, "speedup": a.speedup, "seed": a.seed,
              "warmup": a.warmup}
    print(f"-> {provenance.write_result(run_, figures, lines, a.results, config)}")
    return 0
