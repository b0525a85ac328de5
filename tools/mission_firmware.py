"""Missions on real firmware beside the fake, on the same episodes (issue 12's must-shows).

Runs, one after the other (never two at once: they share two cores), on the same episodes file
(the paper's Fig. 3 episode + ``--seeded`` episodes from seed 12345):

1. the fake (``mav-sat mission --firmware px4``, sitl speed-up ``--fake-speedup``);
2. ``--firmware px4-sih`` and 3. ``--firmware arducopter`` (speed-up ``--speedup``);
4. PX4 SIH under the fake's fault set (``noise=0.5,loss=0.2,delay_ms=100``: applied by the
   world to the ranging and swarm links, not to the autopilots) unless ``--no-faults``.

For each: flight F, the simulator's F, their ratio, reported positions outside the area, the
smallest separation, each vehicle's decision arrival error p50/p99, late arrivals / resnaps /
scan and report waits that timed out (where F is lost), wall time, speed factor and the host's
load average before and after (``os.getloadavg``). Writes results/mission_firmware.json + .md
(``mav_sat.experiments.harness.provenance``: refuses a dirty tree unless ``--allow-dirty``).

    python tools/mission_firmware.py [--vehicles 4] [--policy policies/n4_d.npz] [--seeded 5]
        [--only fake --only px4-sih ...] [--speedup 1] [--fake-speedup 5] [--no-faults]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path
from typing import Any

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.mission import (
    Faults,
    FirmwareMissionConfig,
    MissionConfig,
    run_firmware_mission,
    run_mission,
)

ROOT = Path(__file__).resolve().parent.parent

FAULTS = Faults(noise_m=0.5, loss=0.2, delay_ms=100.0)
RUNS = ("fake", "px4-sih", "arducopter", "px4-sih+faults")
KEEP = ("autopilot", "speed_factor", "speedup", "episodes", "episodes_flown", "sitl_mean_f", "sim_mean_f",
        "sim_mean_f_flown", "ratio", "per_episode", "outside_area_samples", "outside_area_max_m",
        "min_separation_m", "handler_exceptions", "late_arrivals", "resnaps", "scan_waits_timed_out",
        "report_waits_timed_out", "mean_decision_lag_ms", "wall_time_s", "stalled", "note", "exit_codes")


def _controllers(res: dict[str, Any]) -> list[dict[str, Any]]:
    keys = ("arrival_error_m", "late_arrivals", "resnaps", "scan_waits_timed_out", "report_waits_timed_out",
            "mean_decision_lag_ms", "steps_flown", "tracker_births", "resnaps_kept_on_detour", "stale_peer_reports",
            "separation_deflections", "min_peer_horizontal_m")
    return [{k: (c or {}).get(k) for k in keys} for c in res.get("controllers", [])]


def _run_line(name: str, row: dict[str, Any], fake_speedup: float) -> str:
    arr = "; ".join(f"{c['arrival_error_m']['p50']:.2f}/{c['arrival_error_m']['p99']:.2f}"
                    if c["arrival_error_m"] and c["arrival_error_m"].get("p50") is not None else "-"
                    for c in row["controllers"])
    ratio, sep = row["ratio"], row["min_separation_m"]
    late = row["late_arrivals"] if name != "fake" else [c["late_arrivals"] for c in row["controllers"]]
    late_text = "[" + ", ".join("-" if x is None else str(x) for x in late) + "]" if isinstance(late, list) else late
    return (f"{name}: flight F {_f(row['sitl_mean_f'])} vs simulator {_f(row['sim_mean_f_flown'])} -> ratio "
            f"{'-' if ratio is None else f'{ratio:.3f}'}; {row['episodes_flown']}/{row['episodes']} "
            f"episodes; outside-area samples {row['outside_area_samples']}; min separation "
            f"{'not measured' if sep is None else f'{sep:.2f} m'}; arrival error p50/p99 per vehicle (m) {arr}; "
            f"late arrivals {late_text}; wall {row['wall_time_s']:.0f} s; "
            f"speed {row['speed_factor'] or fake_speedup:g}; "
            f"load {'/'.join(f'{x:.2f}' for x in row['load_before'])} -> "
            f"{'/'.join(f'{x:.2f}' for x in row['load_after'])}")


def _f(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def summary_lines(doc: dict[str, Any]) -> list[str]:
    """The .md's lines of a stored result (``tools/render_results.py`` re-renders from them)."""
    return [_run_line(name, row, doc["config"]["fake_speedup"]) for name, row in doc["figures"]["runs"].items()]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="missions on PX4 SIH and ArduCopter beside the fake",
                                 formatter_class=HelpFormatter)
    ap.add_argument("--vehicles", type=int, default=4, help="number of vehicles")
    ap.add_argument("--policy", default=None,
                    help="policy file for the team (default: policies/n4_d.npz of this repository)")
    ap.add_argument("--seeded", type=int, default=5, help="episodes from seed 12345 after the Fig. 3 episode")
    ap.add_argument("--only", action="append", choices=RUNS, help="run only these missions (repeatable)")
    ap.add_argument("--speedup", type=float, default=1.0,
                    help="simulated seconds per wall second of the real firmware (PX4_SIM_SPEED_FACTOR, "
                    "ArduCopter --speedup)")
    ap.add_argument("--fake-speedup", type=float, default=5.0, help="simulated seconds per wall second of the fake")
    ap.add_argument("--instance-base", type=int, default=1,
                    help="first autopilot instance number (PX4 lock files /tmp/px4_lock-N are shared by every "
                    "namespace)")
    ap.add_argument("--no-faults", action="store_true", help="skip the mission under faults")
    ap.add_argument("--name", default="mission_firmware", help="results/<name>.json + .md")
    provenance.add_result_options(ap)
    a = ap.parse_args(argv)
    a.policy = a.policy or str(ROOT / "policies" / "n4_d.npz")
    run = provenance.start_cli(a.name, a, argv)

    from mav_sat.learning.episodes import Episodes, fig3_episode, sample_episodes, save_episodes_file
    from mav_sat.policy import load_policy

    sc = load_policy(a.policy).scenario
    episodes = Episodes.concat([fig3_episode()] + ([sample_episodes(sc, a.seeded, 12345)] if a.seeded else []))
    work = Path(tempfile.mkdtemp(prefix="mav_sat_mission_firmware_"))
    ep_file = work / "episodes.json"
    save_episodes_file(ep_file, episodes)
    wanted = a.only or [r for r in RUNS if not (a.no_faults and r.endswith("+faults"))]
    out: dict[str, Any] = {}
    for name in RUNS:
        if name not in wanted:
            continue
        load = [round(x, 2) for x in os.getloadavg()]
        wd = str(work / name.replace("+", "_"))
        if name == "fake":
            res = run_mission(MissionConfig(vehicles=a.vehicles, policy=a.policy, episodes=None, seed=None,
                                            episodes_file=str(ep_file), speedup=a.fake_speedup, workdir=wd,
                                            port_base=37000))
            res["speed_factor"] = None
        else:
            stack = name.split("+")[0]
            res = run_firmware_mission(FirmwareMissionConfig(
                vehicles=a.vehicles, policy=a.policy, stack=stack, episodes=None, seed=None,
                episodes_file=str(ep_file), speed_factor=a.speedup, instance_base=a.instance_base,
                faults=FAULTS if name.endswith("+faults") else Faults(), workdir=wd))
        row = {k: res.get(k) for k in KEEP}
        row.update(load_before=load, load_after=[round(x, 2) for x in os.getloadavg()],
                   controllers=_controllers(res), workdir=wd)
        out[name] = row
        print(_run_line(name, row, a.fake_speedup), flush=True)
    config = {"vehicles": a.vehicles, "policy": a.policy, "episodes": len(episodes),
              "episodes_are": "Fig. 3 episode + seed 12345", "speed_factor": a.speedup,
              "fake_speedup": a.fake_speedup, "faults": FAULTS.__dict__}
    figures = {"runs": out}
    path = provenance.write_result(run, figures, summary_lines({"figures": figures, "config": config}), a.results,
                                   config)
    print(f"-> {path}")
    return 0


if __name__ == "__main__":
    from mav_sat.errors import run_command

    sys.exit(run_command("tools/mission_firmware.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
