"""The issue's closed-loop acceptance numbers: N=4, the shipped D policy, 20 episodes.

1. no faults: sitl mean F >= 95 % of the learning simulator's mean F on the same episodes;
2. range noise sigma 0.5 m, 20 % packet loss and 100 ms delay (offboard, ranging and swarm
   links): >= 85 %;

and in both, as the sitl counts them (not the controllers): no physics tick with a vehicle's
true position outside the area (``outside_area_samples``) and no exception raised while the
sitl handled a message (``handler_exceptions``: a bug of the fake, not a statistic).

    python tools/mission_check.py [--episodes 20] [--seed 12345] [--speedup 5] [--backend pymavlink]
                                  [--firmware px4] [--json]

Each mission takes about (30 s + ~4 s) * episodes / speedup of wall time. Writes
results/mission_check.json and .md (mav_sat.experiments.harness.provenance).
"""

from __future__ import annotations

import argparse
import json
import sys

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.mission import Faults, MissionConfig, run_mission
from mav_sat.shipped import shipped_policy

CONTROLLER_FIGURES = ("agent", "steps_flown", "decision_latency_ms", "mean_decision_lag_ms", "scan_waits_timed_out",
                      "report_waits_timed_out")
CHECKS = (("no faults", Faults(), 0.95),
          ("noise 0.5 m, 20 % loss, 100 ms delay", Faults(noise_m=0.5, loss=0.2, delay_ms=100.0), 0.85))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="closed-loop F checks of the issue (N=4 D, 20 episodes)",
                                 formatter_class=HelpFormatter)
    ap.add_argument("--episodes", type=int, default=20, help="episodes to sample")
    ap.add_argument("--seed", type=int, default=12345, help="seed of the sampled episodes")
    ap.add_argument("--speedup", type=float, default=5.0, help="simulated seconds per wall second of the sitl")
    ap.add_argument("--backend", default="pymavlink", choices=("pymavlink", "mavsdk"),
                    help="MAVLink library of the controllers' autopilot links")
    ap.add_argument("--firmware", default="px4", choices=("px4", "ardupilot"),
                    help="the fake autopilot's persona (px4, ardupilot)")
    ap.add_argument("--policy", default=None,
                    help="policy file for a team of 4 (default: policies/n4_d.npz of this repository)")
    ap.add_argument("--port-base", type=int, default=36000, help="first of the missions' 50 UDP ports")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    provenance.add_result_options(ap)
    a = ap.parse_args(argv)
    a.policy = a.policy or str(shipped_policy("n4_d.npz"))
    run = provenance.start_cli("mission_check", a, argv)
    lines = []
    ok = True
    out = []
    for name, faults, need in CHECKS:
        res = run_mission(MissionConfig(vehicles=4, policy=a.policy, episodes=a.episodes, seed=a.seed,
                                        speedup=a.speedup, backend=a.backend, autopilot=a.firmware,
                                        faults=faults, port_base=a.port_base))
        ratio = res["ratio"] or 0.0
        passed = (ratio >= need and res["outside_area_samples"] == 0 and res["handler_exceptions"] == 0
                  and res["setpoints_outside_fence"] == 0 and res["episodes_flown"] == res["episodes"])
        ok &= passed
        out.append({"check": name, "need": need, "ratio": ratio, "sitl_mean_f": res["sitl_mean_f"],
                    "sim_mean_f": res["sim_mean_f"], "episodes_flown": res["episodes_flown"],
                    "outside_area_samples": res["outside_area_samples"],
                    "outside_area_max_m": res["outside_area_max_m"],
                    "handler_exceptions": res["handler_exceptions"],
                    "setpoints_outside_fence": res["setpoints_outside_fence"], "passed": passed,
                    "per_episode": res["per_episode"], "wall_time_s": res["wall_time_s"],
                    # each controller's own figures in flight: its decision's compute time and the
                    # (designed, bounded) wait for the scan and the peers' reports before it
                    "controllers": [{k: (c or {}).get(k) for k in CONTROLLER_FIGURES} for c in res["controllers"]]})
        lines.append(f"{name}: sitl F {res['sitl_mean_f']} vs simulator F {res['sim_mean_f']:.2f} -> ratio "
                     f"{ratio:.3f} (need {need}); {res['episodes_flown']}/{res['episodes']} episodes, "
                     f"{res['outside_area_samples']} ticks outside the area (sitl truth), "
                     f"{res['handler_exceptions']} sitl handler exceptions: "
                     f"{'PASS' if passed else 'FAIL'}")
        if not a.json:
            print(lines[-1], flush=True)
    if a.json:
        print(json.dumps(out))
    config = {k: getattr(a, k) for k in ("episodes", "seed", "speedup", "backend", "firmware", "policy")}
    figures = {"checks": out, "all_passed": ok}
    path = provenance.write_result(run, figures, lines, a.results, config)
    print(f"-> {path}", file=sys.stderr if a.json else sys.stdout)
    return 0 if ok else 1

