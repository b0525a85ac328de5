"""``mav-sat mission``: N controller processes around the fake autopilot (the sitl, ``--firmware
px4|ardupilot``) or around N real autopilots with the world on its own (``--firmware
px4-sih|arducopter``); ground-truth F beside the simulator's F."""

from __future__ import annotations

import argparse
import json
import signal

HELP = ("fly a policy with N controller processes around the fake autopilot or real firmware (PX4 SIH, ArduCopter) "
        "and compare F with the simulator")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vehicles", type=int, required=True, metavar="N", help="number of vehicles")
    p.add_argument("--policy", required=True, help="policy file (.npz) for a team of N")
    p.add_argument("--episodes", type=int, default=None, metavar="K", help="episodes to sample (default: 5)")
    p.add_argument("--seed", type=int, default=None, help="seed of the sampled episodes (default: 12345)")
    p.add_argument("--episodes-file", default=None, metavar="FILE",
                   help="episodes file to fly instead of sampled episodes")
    p.add_argument("--firmware", default="px4", choices=("px4", "ardupilot", "px4-sih", "arducopter"),
                   help="what flies: the fake autopilot's PX4 or ArduPilot persona (px4, ardupilot), or real "
                   "firmware (px4-sih: PX4 SIH, arducopter: ArduCopter SITL; found through PX4_SIH_DIR, "
                   "ARDUCOPTER_BIN + ARDUCOPTER_DEFAULTS, or ../shared/autopilots; needs root for a network "
                   "namespace)")
    p.add_argument("--speedup", type=float, default=None,
                   help="simulated seconds per wall second (default: 5 for the fake, which keeps 4 controllers on "
                   "time on 2 busy cores; 1 for real firmware, its PX4_SIM_SPEED_FACTOR / ArduCopter --speedup, "
                   "which keeps 4 controllers on time on 2 loaded cores: docs/sitl.md)")
    p.add_argument("--autopilot-param", action="append", default=[], metavar="NAME=VALUE",
                   help="real firmware: a parameter set on every autopilot at start (repeatable), over the "
                   "mission's lattice tuning (ArduCopter WPNAV_ACCEL=500 and PSC_JERK_XY=20, so it keeps up with "
                   "3 m moves every second; PX4 SIH none; docs/deploy.md section 6)")
    p.add_argument("--instance-base", type=int, default=1,
                   help="real firmware: first autopilot instance number (PX4 lock files /tmp/px4_lock-N are shared "
                   "by every namespace; the tests use 5-9; PX4 teams need no instance 10 and no two 40 apart, e.g. 0..9, 11..39, 51..58)")
    p.add_argument("--backend", default="pymavlink", choices=("pymavlink", "mavsdk"),
                   help="MAVLink library of the controllers' autopilot links")
    p.add_argument("--faults", default="", metavar="SPEC",
                   help="faults and sensor imperfections, comma-separated: noise=SIGMA_M, loss=P, delay_ms=D, "
                   "dup=P, corrupt=P, dropout=P, false=P, kill=AGENT@EPISODE (empty, the default: none)")
    p.add_argument("--port-base", type=int, default=0,
                   help="first of 50 UDP ports for this mission (0: PX4 defaults 14540...)")
    p.add_argument("--signing-key", default="", metavar="FILE",
                   help="MAVLink 2 signing key file (32 raw bytes or 64 hex digits) of the sitl and the controllers; "
                   "empty (the default): no signing")
    p.add_argument("--controller-signing-key", default=None, metavar="FILE",
                   help="key for the controllers only (tests a wrong key)")
    p.add_argument("--workdir", default=None, metavar="DIR",
                   help="folder for logs, truth and the episodes file (default: a new temporary folder)")
    p.add_argument("--save", default=None, metavar="FILE.rrd",
                   help="write a rerun recording of the flight (sitl truth, every controller, simulator, P1)")
    p.add_argument("--keep-logs", default=None, metavar="DIR",
                   help="real firmware: keep each autopilot's own flight log in DIR (uav_<i>.ulg / uav_<i>.bin) "
                   "instead of deleting it with its work folder; with --save, merge them into the recording and "
                   "write each flight's figures beside it (docs/flight-logs.md)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def run(args: argparse.Namespace) -> int:
    import math

    from mav_sat.errors import ExitCode, UsageError, user_values
    from mav_sat.experiments.harness.mission import MissionConfig, parse_faults, run_mission

    if args.firmware in ("px4-sih", "arducopter"):
        return _run_firmware(args)
    if args.keep_logs:
        raise UsageError("--keep-logs keeps real firmware's flight logs (--firmware px4-sih|arducopter)")

    if args.vehicles < 1:
        raise UsageError(f"--vehicles must be >= 1, got {args.vehicles}")
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.episodes_file and (args.episodes is not None or args.seed is not None):
        raise UsageError("give either --episodes-file or --episodes/--seed, not both")
    if args.speedup is None:
        args.speedup = 5.0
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
        episodes_file=args.episodes_file, speedup=args.speedup, autopilot=args.firmware,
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
    return 0 if res["episodes_flown"] == res["episodes"] else int(ExitCode.INCOMPLETE)


def _run_firmware(args: argparse.Namespace) -> int:
    import math

    from mav_sat.errors import ExitCode, UsageError, user_values
    from mav_sat.experiments.harness.mission import FirmwareMissionConfig, parse_faults, run_firmware_mission

    if args.vehicles < 1 or args.vehicles > 10:
        raise UsageError(f"--vehicles must be in 1..10 on real firmware, got {args.vehicles}")
    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    if args.episodes_file and (args.episodes is not None or args.seed is not None):
        raise UsageError("give either --episodes-file or --episodes/--seed, not both")
    speedup = 1.0 if args.speedup is None else args.speedup
    if not (speedup > 0 and math.isfinite(speedup)):
        raise UsageError(f"--speedup must be > 0, got {speedup}")
    if args.instance_base < 0:
        raise UsageError(f"--instance-base must be >= 0, got {args.instance_base}")
    team = range(args.instance_base, args.instance_base + args.vehicles)
    if args.firmware == "px4-sih" and any(i == 10 or i - 40 in team for i in team):
        raise UsageError(f"--instance-base {args.instance_base} with {args.vehicles} vehicles: PX4 instance i sends "
                         "its companion link to UDP 14540 + i, the ground station's 14550 for 10 and instance "
                         "i - 40's own 14580 + (i - 40); PX4 teams need no instance 10 and no two 40 apart, e.g. "
                         "0..9, 11..39 or 51..58")
    for name in ("signing_key", "controller_signing_key", "port_base"):
        if getattr(args, name):
            raise UsageError(f"--{name.replace('_', '-')} is not supported on real firmware yet")
    if args.backend != "pymavlink":
        raise UsageError("real firmware missions fly the pymavlink backend")
    params = []
    for item in args.autopilot_param:
        name, _, val = item.partition("=")
        try:
            params.append((name.strip(), float(val)))
        except ValueError:
            raise UsageError(f"--autopilot-param must be NAME=NUMBER, got {item!r}") from None
        if not name.strip().replace("_", "").isalnum():
            raise UsageError(f"--autopilot-param {item!r}: not a parameter name")
    with user_values():
        faults = parse_faults(args.faults)
    if faults.kill is not None:
        raise UsageError("--faults kill= is the fake's only")
    cfg = FirmwareMissionConfig(
        vehicles=args.vehicles, policy=args.policy, stack=args.firmware,
        episodes=None if args.episodes_file else (5 if args.episodes is None else args.episodes),
        seed=None if args.episodes_file else (12345 if args.seed is None else args.seed),
        episodes_file=args.episodes_file, speed_factor=speedup, instance_base=args.instance_base,
        autopilot_params=tuple(params), faults=faults, workdir=args.workdir, record=args.save,
        keep_logs=args.keep_logs)

    def on_term(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt  # unwinds run_firmware_mission, which stops everything it started

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        try:
            res = run_firmware_mission(cfg)
        except RuntimeError as exc:
            raise UsageError(str(exc)) from exc
    finally:
        signal.signal(signal.SIGTERM, old)
    if args.json:
        print(json.dumps(res))
    else:
        print(f"mission: N={res['vehicles']} on {res['autopilot']} x{res['speed_factor']}: "
              f"{res['episodes_flown']}/{res['episodes']} episodes flown in {res['wall_time_s']:.0f} s wall "
              f"(load {res['load_start']} -> {res['load_end']})")
        for r in res["per_episode"]:
            print(f"  episode {r['episode']:3d}: flight F = {r['sitl_f']}, simulator F = {r['sim_f']:.0f}")
        if res["sitl_mean_f"] is not None:
            print(f"  mean F: flight {res['sitl_mean_f']:.2f}, simulator {res['sim_mean_f_flown']:.2f} "
                  f"(ratio {res['ratio']:.3f})")
        print(f"  autopilots' reports: {res['outside_area_samples']} positions outside the area (farthest "
              f"{res['outside_area_max_m']} m); min separation {res['min_separation_m']} m")
        arr = ", ".join(f"{a['p50']:.2f}/{a['p99']:.2f}" if a and a.get("p50") is not None else "-"
                        for a in res["arrival_error_m"])
        print(f"  arrival error p50/p99 per vehicle (m): {arr}")
        if res["note"] or res["stalled"]:
            print(f"  {res['note'] or 'stalled'}; see the logs")
        print(f"  logs: {res['workdir']}")
        if res.get("flight_logs"):
            print(f"  autopilots' flight logs: {', '.join(res['flight_logs'].values())}")
        merged = res.get("flight_logs_merged") or {}
        if merged.get("error"):
            print(f"  flight logs not merged: {merged['error']}")
        for a, al in sorted((merged.get("alignment") or {}).items()):
            print(f"  {a}'s log: clock offset {al['offset_s']:+.3f} s, residual vs the world's truth p50/p99 "
                  f"{al['residual_m']['p50']}/{al['residual_m']['p99']} m")
        if merged.get("figures_files"):
            print(f"  per-flight figures: {', '.join(merged['figures_files'])}")
        if args.save:
            print(f"  recording: {args.save}  (open it with: rerun {args.save})")
    return 0 if res["episodes_flown"] == res["episodes"] else int(ExitCode.INCOMPLETE)
