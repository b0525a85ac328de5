"""``mav-sat mission``: sitl + N controller processes; ground-truth F beside the simulator's F."""

from __future__ import annotations

import argparse
import json
import signal

HELP = "fly a policy with N controller processes against the sitl and compare F with the simulator"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicles", type=int, required=True, metavar="N", help="number of vehicles")
    p.add_argument("--policy", required=True, help="policy file (.npz) for a team of N")
    p.add_argument("--episodes", type=int, default=None, metavar="K", help="episodes to sample (default 5)")
    p.add_argument("--seed", type=int, default=None, help="seed of the sampled episodes (default 12345)")
    p.add_argument("--episodes-file", default=None, metavar="F", help="episodes file instead")
    p.add_argument("--speedup", type=float, default=5.0,
                   help="sitl speed-up (simulated s per wall s); 5 keeps 4 controllers on time on 2 busy cores")
    p.add_argument("--autopilot", default="px4", choices=("px4", "ardupilot"), help="sitl persona")
    p.add_argument("--backend", default="pymavlink", choices=("pymavlink", "mavsdk"),
                   help="controllers' MAVLink backend")
    p.add_argument("--faults", default="", metavar="SPEC",
                   help="noise=SIGMA_M,loss=P,delay_ms=D,dup=P,corrupt=P,dropout=P,false=P,kill=AGENT@EPISODE")
    p.add_argument("--port-base", type=int, default=0,
                   help="first of 50 UDP ports for this mission (0: PX4 defaults 14540...)")
    p.add_argument("--signing-key", default="", metavar="FILE", help="MAVLink 2 signing key (sitl and controllers)")
    p.add_argument("--controller-signing-key", default=None, metavar="FILE",
                   help="key for the controllers only (tests a wrong key)")
    p.add_argument("--workdir", default=None, help="folder for logs, truth and the episodes file")
    p.add_argument("--save", default=None, metavar="FILE.rrd",
                   help="write a rerun recording of the flight (sitl truth, every controller, simulator, P1)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import math

    from mav_sat.errors import UsageError, user_values
    from mav_sat.experiments.mission import MissionConfig, parse_faults, run_mission

    if args.vehicles < 1:
        raise UsageError(f"--vehicles must be >= 1, got {args.vehicles}")
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.episodes_file and (args.episodes is not None or args.seed is not None):
        raise UsageError("give either --episodes-file or --episodes/--seed, not both")
    if not (args.speedup > 0 and math.isfinite(args.speedup)):
        raise UsageError(f"--speedup must be > 0, got {args.speedup}")
    if args.port_base and args.vehicles > 10:
        raise UsageError("--port-base layouts hold at most 10 vehicles; use the PX4 defaults (0)")
    with user_values():
        faults = parse_faults(args.faults)
    cfg = MissionConfig(
        vehicles=args.vehicles, policy=args.policy,
        episodes=None if args.episodes_file else (5 if args.episodes is None else args.episodes),
        seed=None if args.episodes_file else (12345 if args.seed is None else args.seed),
        episodes_file=args.episodes_file, speedup=args.speedup, autopilot=args.autopilot,
        backend=args.backend, faults=faults, port_base=args.port_base,
        signing_key=args.signing_key, controller_signing_key=args.controller_signing_key,
        workdir=args.workdir, record=args.save)

    def on_term(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt  # unwinds run_mission, which stops every process it started

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        res = run_mission(cfg)
    finally:
        signal.signal(signal.SIGTERM, old)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"mission: N={res['vehicles']} {res['autopilot']}/{res['backend']} x{res['speedup']}: "
              f"{res['episodes_flown']}/{res['episodes']} episodes flown")
        for r in res["per_episode"]:
            print(f"  episode {r['episode']:3d}: sitl F = {r['sitl_f']}, simulator F = {r['sim_f']:.0f}")
        if res["sitl_mean_f"] is not None:
            print(f"  mean F: sitl {res['sitl_mean_f']:.2f}, simulator {res['sim_mean_f_flown']:.2f} "
                  f"(ratio {res['ratio']:.3f})")
        print(f"  sitl truth: physics ticks with a vehicle outside the area {res['outside_area_samples']} "
              f"(farthest {res['outside_area_max_m']} m); sitl handler exceptions {res['handler_exceptions']}; "
              f"setpoints the controllers refused at the fence {res['setpoints_outside_fence']}")
        if res["stalled"]:
            print("  the mission stalled (no ground truth for minutes: a vehicle never got ready); see the logs")
        print(f"  logs: {res['workdir']}")
        if args.save:
            print(f"  recording: {args.save}  (open it with: rerun {args.save})")
    return 0 if res["episodes_flown"] == res["episodes"] else 1
