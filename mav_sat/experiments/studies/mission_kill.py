"""Every controller of a firmware mission killed at once mid-episode (issue 22's must-show).

A four-vehicle mission on real PX4 SIH (or ArduCopter) started with the parameters the pre-flight
checks ask for (``mav_sat.experiments.harness.mission.real.vehicle_params``: a return on a lost companion,
each RTL altitude at its agent's layer); ``--kill-after-s`` wall seconds after the first scored
step every ``mav-sat fly`` gets SIGKILL at once, and the autopilots are left to their own failsafe
for ``--wait-s``. Prints one JSON object: the smallest 3-D distance between two airborne vehicles
over the whole run and where it happened (the world's, from the autopilots' own
GLOBAL_POSITION_INT), and for each vehicle its last report (armed, flight mode, position) and its
distance from its home.

    python tools/mission_kill.py [--firmware px4-sih] [--vehicles 4] [--kill-after-s 20] [--wait-s 150]
        [--instance-base 1]   # set MAV_SAT_FIRMWARE_INSTANCES-style numbers apart from other runs
"""

from __future__ import annotations

import argparse
import json
import math

from mav_sat.experiments.harness.mission import FirmwareMissionConfig, run_firmware_mission
from mav_sat.shipped import shipped_policy


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="kill every controller of a firmware mission at once")
    ap.add_argument("--firmware", default="px4-sih", choices=("px4-sih", "arducopter"),
                    help="the real firmware the team flies: px4-sih or arducopter")
    ap.add_argument("--vehicles", type=int, default=4, help="vehicles in the team")
    ap.add_argument("--policy", default=str(shipped_policy("n4_d.npz")), help="policy file for the team")
    ap.add_argument("--kill-after-s", type=float, default=20.0,
                    help="SIGKILL every controller this many wall seconds after the first scored step")
    ap.add_argument("--wait-s", type=float, default=150.0,
                    help="wall seconds the autopilots get after the kill to come down on their own")
    ap.add_argument("--instance-base", type=int, default=1, help="first autopilot instance number")
    ap.add_argument("--workdir", default=None, help="folder for logs and truth (default: a temporary folder)")
    a = ap.parse_args(argv)
    res = run_firmware_mission(FirmwareMissionConfig(
        vehicles=a.vehicles, policy=a.policy, stack=a.firmware, episodes=1, instance_base=a.instance_base,
        kill_after_s=a.kill_after_s, kill_wait_s=a.wait_s, workdir=a.workdir))
    final = []
    for f in res["final"]:
        if f is None or f.get("xyz") is None:
            final.append(f)
            continue
        (x, y, _), (hx, hy) = f["xyz"], f["home_xy"]
        final.append({**f, "from_home_m": round(math.hypot(x - hx, y - hy), 2)})
    out = {"stack": a.firmware, "vehicles": a.vehicles, "killed_after_wall_s": res["killed_after_wall_s"],
           "kill_after_s": a.kill_after_s, "wait_s": a.wait_s, "min_separation_m": res["min_separation_m"],
           "min_separation_at": res["world"].get("min_separation_at"), "final": final,
           "vehicle_params": res["vehicle_params"], "note": res["note"], "exit_codes": res["exit_codes"],
           "wall_time_s": res["wall_time_s"], "load_start": res["load_start"], "load_end": res["load_end"],
           "workdir": res["workdir"]}
    print(json.dumps(out, indent=1))
    landed = [f for f in final if f and not f["armed"] and f.get("from_home_m", math.inf) < 3.0]
    return 0 if len(landed) == a.vehicles else 1

