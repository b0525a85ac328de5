"""A policy flown closed-loop on the fake at several speed-ups: flight F beside the simulator's on the
same episodes, and whether the controllers kept time (issue 15: 8 vehicles with n8_m4.npz on 2 cores).

    python tools/mission_team.py [--policy policies/beyond/n8_m4.npz] [--vehicles 8] [--episodes 6]
                                 [--seed 12345] [--speedups 1.0,0.5] [--name mission_n8_m4] [--json]
                                 [--horizontal-separation-m SEP]

One ``mav_sat.experiments.harness.mission.run_mission`` per speed-up (the same episodes, sampled from the
policy's own scenario). Per speed-up it stores the sitl's ground-truth F and the simulator's F per
episode, the sitl's safety counts (ticks outside the area, handler exceptions), and each
controller's timing figures: decisions flown, late arrivals and re-snaps (the vehicle not at its
cell at the next decision), scan and report waits that timed out (a decision taken without a
peer's report or its own scan of that step), the mean lag of a decision after its designed time
(simulated ms) and its compute time (p50 / p99 wall ms). The host's load average (``os.getloadavg``,
what ``uptime`` prints) is recorded before and after each run: the host is shared. With
``--horizontal-separation-m`` the team's separation (issue 22; 0: off, the paper's stack) goes to
the sitl's world and every controller, and the sitl's smallest horizontal distance between two
airborne vehicles (per protocol state) is kept. Writes
results/<name>.json and .md (mav_sat.experiments.harness.provenance).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.mission import MissionConfig, run_mission
from mav_sat.shipped import shipped_policy

#: The mission's figures kept per speed-up (mav_sat.experiments.harness.mission.run_mission).
KEPT = ("episodes", "episodes_flown", "sitl_mean_f", "sim_mean_f", "sim_mean_f_flown", "ratio", "per_episode",
        "outside_area_samples", "outside_area_max_m", "handler_exceptions", "setpoints_outside_fence", "stalled",
        "wall_time_s", "exit_codes", "min_horizontal_m", "min_horizontal_by_state_m")
TIMING = ("steps_flown", "late_arrivals", "resnaps", "scan_waits_timed_out", "report_waits_timed_out",
          "stale_peer_reports")


def timing_summary(controllers: list[dict | None]) -> dict:
    """The controllers' timing figures: totals, and the worst controller's lag and compute time."""
    cs = [c or {} for c in controllers]
    out: dict = {k: sum(int(c.get(k) or 0) for c in cs) for k in TIMING}
    lags = [c["mean_decision_lag_ms"] for c in cs if c.get("mean_decision_lag_ms") is not None]
    out["controllers_reporting"] = sum(1 for c in controllers if c)
    out["mean_decision_lag_ms"] = sum(lags) / len(lags) if lags else None
    out["max_mean_decision_lag_ms"] = max(lags) if lags else None
    for q in ("p50", "p99"):
        v = [c["decision_latency_ms"][q] for c in cs if (c.get("decision_latency_ms") or {}).get(q) is not None]
        out[f"max_compute_{q}_ms"] = max(v) if v else None
    return out


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def _run_line(r: dict) -> str:
    t, ratio = r["timing"], r["ratio"]
    return (f"speed-up {r['speedup']:g}: flight F {_f(r['sitl_mean_f'])} vs simulator F "
            f"{_f(r['sim_mean_f_flown'])} on the {r['episodes_flown']}/{r['episodes']} episodes flown (ratio "
            f"{'n/a' if ratio is None else f'{ratio:.3f}'}); {t['steps_flown']} decisions by "
            f"{t['controllers_reporting']} controllers, {t['late_arrivals']} late "
            f"arrivals, {t['resnaps']} re-snaps, {t['scan_waits_timed_out']} scan and {t['report_waits_timed_out']} "
            f"report waits timed out, mean decision lag {t['mean_decision_lag_ms']:.1f} ms (worst controller "
            f"{t['max_mean_decision_lag_ms']:.1f}), compute p99 <= {t['max_compute_p99_ms']:.1f} ms; "
            f"{r['outside_area_samples']} ticks outside the area, {r['handler_exceptions']} sitl handler exceptions; "
            f"load {r['load_avg_before'][0]:.2f} -> {r['load_avg_after'][0]:.2f}; {r['wall_time_s']:.0f} s wall"
            + _separation(r))


def _separation(r: dict) -> str:
    """The separation's figures of a run that has them (runs stored before issue 22 have none)."""
    if r.get("min_horizontal_m") is None:
        return ""
    by_state = ", ".join(f"{k} {v:.2f}" for k, v in sorted((r.get("min_horizontal_by_state_m") or {}).items()))
    sep = r.get("horizontal_separation_m")
    deflections = sum(int((c or {}).get("separation_deflections") or 0) for c in r.get("controllers") or [])
    return (f"; horizontal separation {'default' if sep is None else f'{sep:g} m'}: smallest horizontal distance "
            f"between two airborne vehicles {r['min_horizontal_m']:.2f} m ({by_state}), {deflections} deflections")


def summary_lines(doc: dict) -> list[str]:
    """The .md's lines of a stored result (``tools/render_results.py`` re-renders from them)."""
    return [_run_line(r) for r in doc["figures"]["runs"]]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="a policy flown on the fake at several speed-ups",
                                 formatter_class=HelpFormatter)
    ap.add_argument("--policy", default=None,
                    help="policy file for the team (default: policies/beyond/n8_m4.npz of this repository)")
    ap.add_argument("--vehicles", type=int, default=8, help="number of vehicles")
    ap.add_argument("--episodes", type=int, default=6, help="episodes to sample")
    ap.add_argument("--seed", type=int, default=12345, help="seed of the sampled episodes")
    ap.add_argument("--speedups", default="1.0,0.5", help="comma-separated sitl speed-ups (simulated s per wall s)")
    ap.add_argument("--port-base", type=int, default=37200, help="first of the missions' 50 UDP ports")
    ap.add_argument("--name", default="mission_n8_m4", help="result name (results/<name>.json)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--horizontal-separation-m", type=float, default=None, metavar="SEP",
                    help="the team's horizontal separation for the sitl's world and every controller "
                         "(default: both defaults; 0: off)")
    provenance.add_result_options(ap)
    a = ap.parse_args(argv)
    a.policy = a.policy or str(shipped_policy("beyond/n8_m4.npz"))
    try:
        speedups = [float(s) for s in a.speedups.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--speedups: numbers separated by commas, got {a.speedups!r}")
    run = provenance.start_cli(a.name, a, argv)
    runs = []
    for speed in speedups:
        load_before = os.getloadavg()
        res = run_mission(MissionConfig(vehicles=a.vehicles, policy=a.policy, episodes=a.episodes, seed=a.seed,
                                        speedup=speed, port_base=a.port_base,
                                        horizontal_separation_m=a.horizontal_separation_m))
        load_after = os.getloadavg()
        t = timing_summary(res["controllers"])
        runs.append({"speedup": speed, "horizontal_separation_m": a.horizontal_separation_m,
                     "load_avg_before": [round(x, 2) for x in load_before],
                     "load_avg_after": [round(x, 2) for x in load_after],
                     **{k: res[k] for k in KEPT}, "timing": t, "controllers": res["controllers"]})
        if not a.json:
            print(_run_line(runs[-1]), flush=True)
    if a.json:
        print(json.dumps(runs))
    config = {"policy": a.policy, "vehicles": a.vehicles, "episodes": a.episodes, "seed": a.seed,
              "speedups": speedups}
    figures = {"runs": runs}
    path = provenance.write_result(run, figures, summary_lines({"figures": figures, "config": config}), a.results,
                                   config)
    print(f"-> {path}", file=sys.stderr if a.json else sys.stdout)
    return 0

