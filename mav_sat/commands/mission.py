"""``mav-sat mission``: N controller processes around the fake autopilot (the sitl, ``--firmware
px4|ardupilot``) or around N real autopilots with the world on its own (``--firmware
px4-sih|arducopter``); ground-truth F beside the simulator's F.

Options are generated from :class:`MissionOptions`; :func:`mission_config` turns them into the
mission runner's configuration of the backend that flies (``MissionConfig`` of the fake,
``FirmwareMissionConfig`` of real firmware), whose checks refuse bad values in one line.
"""

from __future__ import annotations

import argparse
import json
import signal
from dataclasses import dataclass
from typing import Any, Literal

HELP = ("fly a policy with N controller processes around the fake autopilot or real firmware (PX4 SIH, ArduCopter) "
        "and compare F with the simulator")

FIRMWARE = ("px4-sih", "arducopter")
METAVARS = {"vehicles": "N", "episodes": "K", "episodes_file": "FILE", "autopilot_param": "NAME=VALUE",
            "faults": "SPEC", "signing_key": "FILE", "controller_signing_key": "FILE", "workdir": "DIR",
            "save": "FILE.rrd", "keep_logs": "DIR"}


@dataclass(frozen=True)
class MissionOptions:
    """The command line of ``mav-sat mission``.

    Attributes:
        vehicles: number of vehicles
        policy: policy file (.npz) for a team of N
        episodes: episodes to sample
        seed: seed of the sampled episodes
        episodes_file: episodes file to fly instead of sampled episodes
        firmware: what flies: the fake autopilot's PX4 or ArduPilot persona (px4, ardupilot), or real
            firmware (px4-sih: PX4 SIH, arducopter: ArduCopter SITL; found through PX4_SIH_DIR,
            ARDUCOPTER_BIN + ARDUCOPTER_DEFAULTS, or ../shared/autopilots; needs root for a network
            namespace)
        speedup: simulated seconds per wall second (default: 5 for the fake, which keeps 4 controllers
            on time on 2 busy cores; 1 for real firmware, its PX4_SIM_SPEED_FACTOR / ArduCopter
            --speedup, which keeps 4 controllers on time on 2 loaded cores: docs/sitl.md)
        autopilot_param: real firmware: a parameter set on every autopilot at start (repeatable), over
            the mission's lattice tuning (ArduCopter WPNAV_ACCEL=500 and PSC_JERK_XY=20, so it keeps up
            with 3 m moves every second; PX4 SIH none; docs/deploy.md section 6)
        instance_base: real firmware: first autopilot instance number (PX4 lock files /tmp/px4_lock-N
            are shared by every namespace; the tests use 5-9; PX4 teams need no instance 10 and no two
            40 apart, e.g. 0..9, 11..39, 51..58)
        backend: MAVLink library of the controllers' autopilot links
        faults: faults and sensor imperfections, comma-separated: noise=SIGMA_M, loss=P, delay_ms=D,
            dup=P, corrupt=P, dropout=P, false=P, kill=AGENT@EPISODE (empty, the default: none)
        port_base: first of 50 UDP ports for this mission (0: PX4 defaults 14540...)
        signing_key: MAVLink 2 signing key file (32 raw bytes or 64 hex digits) of the sitl and the
            controllers; empty (the default): no signing
        controller_signing_key: key for the controllers only (tests a wrong key)
        workdir: folder for logs, truth and the episodes file (default: a new temporary folder)
        save: write a rerun recording of the flight (sitl truth, every controller, simulator, P1)
        keep_logs: real firmware: keep each autopilot's own flight log in DIR (uav_<i>.ulg /
            uav_<i>.bin) instead of deleting it with its work folder; with --save, merge them into the
            recording and write each flight's figures beside it (docs/flight-logs.md)
        json: print one JSON object
    """

    vehicles: int
    policy: str
    episodes: int = 5
    seed: int = 12345
    episodes_file: str = ""
    firmware: Literal["px4", "ardupilot", "px4-sih", "arducopter"] = "px4"
    speedup: float | None = None
    autopilot_param: tuple[str, ...] = ()
    instance_base: int = 1
    backend: Literal["pymavlink", "mavsdk"] = "pymavlink"
    faults: str = ""
    port_base: int = 0
    signing_key: str = ""
    controller_signing_key: str | None = None
    workdir: str | None = None
    save: str | None = None
    keep_logs: str | None = None
    json: bool = False


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mav_sat._util.cli_options import add_dataclass_options

    names = add_dataclass_options(p, MissionOptions, required=("vehicles", "policy"), metavars=METAVARS,
                                  flags=("json",))
    p.set_defaults(_mission_names=names)


def mission_config(opts: MissionOptions, given: set[str]) -> Any:
    """The runner's configuration of the backend ``opts.firmware`` names (UsageError / ConfigError
    for what it refuses). ``given``: the options on the command line (for the ones that exclude
    each other)."""
    from mav_sat.errors import UsageError, user_values
    from mav_sat.experiments.harness.mission import FirmwareMissionConfig, MissionConfig, parse_faults

    if opts.episodes_file and given & {"episodes", "seed"}:
        raise UsageError("give either --episodes-file or --episodes/--seed, not both")
    common: dict[str, Any] = {"vehicles": opts.vehicles, "policy": opts.policy, "workdir": opts.workdir,
                              "record": opts.save, "episodes": None, "seed": None, "episodes_file": opts.episodes_file}
    if not opts.episodes_file:
        common.update(episodes=opts.episodes, seed=opts.seed, episodes_file=None)
    speed: dict[str, Any] = {} if opts.speedup is None else {"speedup": opts.speedup}
    if opts.firmware not in FIRMWARE:
        if opts.keep_logs:
            raise UsageError("--keep-logs keeps real firmware's flight logs (--firmware px4-sih|arducopter)")
        with user_values():
            return MissionConfig(**common, **speed, autopilot=opts.firmware, backend=opts.backend,
                                 faults=parse_faults(opts.faults), port_base=opts.port_base,
                                 signing_key=opts.signing_key, controller_signing_key=opts.controller_signing_key)
    for name in ("signing_key", "controller_signing_key", "port_base"):
        if getattr(opts, name):
            raise UsageError(f"--{name.replace('_', '-')} is not supported on real firmware yet")
    if opts.backend != "pymavlink":
        raise UsageError("real firmware missions fly the pymavlink backend")
    with user_values():
        return FirmwareMissionConfig(**common, stack=opts.firmware, instance_base=opts.instance_base,
                                     speed_factor=speed.get("speedup", FirmwareMissionConfig.speed_factor),
                                     autopilot_params=_autopilot_params(opts.autopilot_param),
                                     faults=parse_faults(opts.faults), keep_logs=opts.keep_logs)


def _autopilot_params(items: tuple[str, ...]) -> tuple[tuple[str, float], ...]:
    from mav_sat.errors import UsageError

    params = []
    for item in items:
        name, _, val = item.partition("=")
        try:
            params.append((name.strip(), float(val)))
        except ValueError:
            raise UsageError(f"--autopilot-param must be NAME=NUMBER, got {item!r}") from None
        if not name.strip().replace("_", "").isalnum():
            raise UsageError(f"--autopilot-param {item!r}: not a parameter name")
    return tuple(params)


def run(args: argparse.Namespace) -> int:
    from mav_sat._util.cli_options import overrides_from_args
    from mav_sat.errors import ExitCode, UsageError
    from mav_sat.experiments.harness import mission

    given = overrides_from_args(args, args._mission_names)
    opts = MissionOptions(**given)
    cfg = mission_config(opts, set(given))
    real = opts.firmware in FIRMWARE

    def on_term(_signum: int, _frame: object) -> None:
        raise KeyboardInterrupt  # unwinds the runner, which stops every process it started

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        try:
            res = mission.run_firmware_mission(cfg) if real else mission.run_mission(cfg)
        except RuntimeError as exc:
            if not real:
                raise
            raise UsageError(str(exc)) from exc  # no firmware, no namespace, an autopilot that never got ready
    finally:
        signal.signal(signal.SIGTERM, old)
    if opts.json:
        print(json.dumps(res))
    else:
        for line in (_firmware_lines if real else _fake_lines)(res):
            print(line)
        if opts.save:
            print(f"  recording: {opts.save}  (open it with: rerun {opts.save})")
    return 0 if res["episodes_flown"] == res["episodes"] else int(ExitCode.INCOMPLETE)


def _f_lines(res: dict[str, Any], what: str) -> list[str]:
    """F per episode and the means: the world's truth (``what``) beside the simulator's."""
    out = [f"  episode {r['episode']:3d}: {what} F = {r['sitl_f']}, simulator F = {r['sim_f']:.0f}"
           for r in res["per_episode"]]
    if res["sitl_mean_f"] is not None:
        out.append(f"  mean F: {what} {res['sitl_mean_f']:.2f}, simulator {res['sim_mean_f_flown']:.2f} "
                   f"(ratio {res['ratio']:.3f})")
    return out


def _fake_lines(res: dict[str, Any]) -> list[str]:
    out = [f"mission: N={res['vehicles']} {res['autopilot']}/{res['backend']} x{res['speedup']}: "
           f"{res['episodes_flown']}/{res['episodes']} episodes flown"]
    out += _f_lines(res, "sitl")
    out.append(f"  sitl truth: physics ticks with a vehicle outside the area {res['outside_area_samples']} "
               f"(farthest {res['outside_area_max_m']} m); sitl handler exceptions {res['handler_exceptions']}; "
               f"setpoints the controllers refused at the fence {res['setpoints_outside_fence']}")
    if res["stalled"]:
        out.append("  the mission stalled (no ground truth for minutes: a vehicle never got ready); see the logs")
    return [*out, f"  logs: {res['workdir']}"]


def _firmware_lines(res: dict[str, Any]) -> list[str]:
    out = [f"mission: N={res['vehicles']} on {res['autopilot']} x{res['speed_factor']}: "
           f"{res['episodes_flown']}/{res['episodes']} episodes flown in {res['wall_time_s']:.0f} s wall "
           f"(load {res['load_start']} -> {res['load_end']})"]
    out += _f_lines(res, "flight")
    out.append(f"  autopilots' reports: {res['outside_area_samples']} positions outside the area (farthest "
               f"{res['outside_area_max_m']} m); min separation {res['min_separation_m']} m")
    arr = ", ".join(f"{a['p50']:.2f}/{a['p99']:.2f}" if a and a.get("p50") is not None else "-"
                    for a in res["arrival_error_m"])
    out.append(f"  arrival error p50/p99 per vehicle (m): {arr}")
    if res["note"] or res["stalled"]:
        out.append(f"  {res['note'] or 'stalled'}; see the logs")
    out.append(f"  logs: {res['workdir']}")
    if res.get("flight_logs"):
        out.append(f"  autopilots' flight logs: {', '.join(res['flight_logs'].values())}")
    merged = res.get("flight_logs_merged") or {}
    if merged.get("error"):
        out.append(f"  flight logs not merged: {merged['error']}")
    for a, al in sorted((merged.get("alignment") or {}).items()):
        out.append(f"  {a}'s log: clock offset {al['offset_s']:+.3f} s, residual vs the world's truth p50/p99 "
                   f"{al['residual_m']['p50']}/{al['residual_m']['p99']} m")
    if merged.get("figures_files"):
        out.append(f"  per-flight figures: {', '.join(merged['figures_files'])}")
    return out
