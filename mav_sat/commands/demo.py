"""``mav-sat demo``: the main job on its defaults, a closed-loop flight in the sitl.

Four controller processes fly the shipped N=4 D policy on four sitl vehicles (PX4 persona,
pymavlink) over the paper's Fig. 3 episode and a few seeded ones. The flight is recorded (when
rerun-sdk and numba are installed, the viz and train extras: the core install flies without) to
``runs/demo/flight.rrd`` (sitl ground truth, every controller's beliefs, and the simulator
and P1 on the same episodes), and the score in the sitl is printed beside the learning
simulator's, P1's and the paper's.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "fly the shipped N=4 D policy in the sitl (Fig. 3 episode + seeded ones), record it, print the scores"

#: The shipped policy flown when ``--policy`` is not given (mav_sat.shipped finds it installed or in a checkout).
DEFAULT_POLICY = "n4_d.npz"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", type=Path, default=None,
                   help=f"policy file to fly (default: the shipped policies/{DEFAULT_POLICY})")
    p.add_argument("--seeded", type=int, default=2, metavar="K",
                   help="seeded episodes (seed 12345) flown after the Fig. 3 episode")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="folder for the recording and logs")
    p.add_argument("--speedup", type=float, default=5.0, help="simulated seconds per wall second of the sitl")
    p.add_argument("--no-record", action="store_true", help="do not write the rerun recording")


def run(args: argparse.Namespace) -> int:
    import importlib.util
    import math

    import numpy as np

    from mav_sat.errors import ExitCode, UsageError
    from mav_sat.experiments.harness.mission import MissionConfig, run_mission
    from mav_sat.experiments.studies.paper import paper_value
    from mav_sat.learning.episodes import Episodes, fig3_episode, sample_episodes, save_episodes_file
    from mav_sat.optimal import solve_episodes
    from mav_sat.policy import load_policy
    from mav_sat.shipped import shipped_policy

    if args.seeded < 0:
        raise UsageError(f"--seeded must be >= 0, got {args.seeded}")
    if not (args.speedup > 0 and math.isfinite(args.speedup)):
        raise UsageError(f"--speedup must be > 0, got {args.speedup}")
    if args.policy is None:
        args.policy = shipped_policy(DEFAULT_POLICY)
    policy = load_policy(args.policy)
    sc = policy.scenario
    parts = [fig3_episode()] + ([sample_episodes(sc, args.seeded, 12345)] if args.seeded else [])
    episodes = Episodes.concat(parts)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    ep_file = out / "episodes.json"
    save_episodes_file(ep_file, episodes)
    record = None if args.no_record else str(out / "flight.rrd")
    missing = [name for name, module in (("rerun-sdk", "rerun"), ("numba", "numba"))
               if importlib.util.find_spec(module) is None]
    if record and missing:
        # the core install (a companion computer's) flies without them: the recording needs the
        # viewer's package, and the simulator's and P1's part of it the compiled kernel
        print(f"{' and '.join(missing)} not installed: flying without a recording "
              "(pip install 'mav_sat[viz,train]' for one)")
        record = None
    print(f"flying {len(episodes)} episode(s) with {sc.n_agents} sitl vehicles and {sc.n_agents} controller "
          f"processes ({args.policy.name}, speed-up {args.speedup:g}) ...", flush=True)
    result = run_mission(MissionConfig(vehicles=sc.n_agents, policy=str(args.policy), episodes=None, seed=None,
                                       episodes_file=str(ep_file), speedup=args.speedup,
                                       workdir=str(out / "work"), record=record))
    p1 = solve_episodes(sc, episodes).per_episode_f
    names = ["Fig. 3"] + [f"seed 12345 #{i}" for i in range(args.seeded)]
    print(f"\n{'episode':<16}{'flight (sitl)':>14}{'simulator':>11}{'P1':>6}")
    for name, row, p in zip(names, result["per_episode"], p1, strict=True):
        fl = "—" if row["sitl_f"] is None else f"{row['sitl_f']:g}"
        print(f"{name:<16}{fl:>14}{row['sim_f']:>11g}{p:>6g}")
    flown = [r for r in result["per_episode"] if r["sitl_f"] is not None]
    if flown:
        print(f"{'mean':<16}{result['sitl_mean_f']:>14.2f}{result['sim_mean_f_flown']:>11.2f}"
              f"{float(np.mean(p1[: len(flown)])):>6.2f}   (F: targets detected, summed over 30 steps; max 60)")
    paper_d, paper_p1 = paper_value(sc.n_agents, policy.reward), paper_value(sc.n_agents, "P1")
    if paper_d and paper_p1:
        print(f"paper, Table 1 (N={sc.n_agents}): {policy.reward} {paper_d[0]:.2f}, P1 {paper_p1[0]:.2f} "
              f"(means over 1000s of episodes)")
    print(f"wall time {result['wall_time_s']:.0f} s; physics ticks with a vehicle outside the area (sitl "
          f"truth): {result['outside_area_samples']}; sitl handler exceptions: {result['handler_exceptions']}; "
          f"logs in {out / 'work'}")
    if record and Path(record).exists():
        print(f"recording: {record}   open it with:  rerun {record}")
    if len(flown) < len(episodes):
        print(f"only {len(flown)} of {len(episodes)} episodes were flown to the end; see the logs")
        return int(ExitCode.INCOMPLETE)
    return 0
