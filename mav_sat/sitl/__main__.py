"""``python -m mav_sat.sitl`` / ``mav-sat-sitl``: the command line of the sitl.

``main(argv)`` is importable and returns an exit code, so tests call it in-process: 0 ok;
2 for an error the user can fix (a :class:`mav_sat.errors.UserError`: bad arguments, files,
keys; or a file that cannot be opened), printed as one line (with ``-v`` the traceback too);
a socket that cannot be bound (a port in use) is 2 as well, one line; any other exception is a
bug: its traceback is printed, always, and the exit code is 1. Options are generated from
``mav_sat.sitl.config.SitlConfig`` and ``VehicleLimits``, the recording flags from ``mav_sat.viz``
(rerun is imported only when ``--save`` or ``--rerun-connect`` is given); SIGINT and SIGTERM stop
the loop cleanly and print the summary (``--json``: as JSON on stdout).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import signal
import sys
from collections.abc import Sequence
from typing import Any

from mav_sat._util.cli_options import HelpFormatter, add_dataclass_options, attach_negative_values, overrides_from_args
from mav_sat.errors import ExitCode, UsageError, one_line, run_command, user_values
from mav_sat.learning.episodes import load_episodes_file, sample_episodes
from mav_sat.learning.scenario import Scenario
from mav_sat.sitl.config import (
    LINK_KINDS,
    SitlConfig,
    VehicleLimits,
    parse_blackout,
    parse_fault,
    parse_kill_heartbeat,
)
from mav_sat.viz.options import add_recording_args, options_from_args, start

log = logging.getLogger("sitl")

#: Scenario fields offered on the command line (the others keep the paper's values).
SCENARIO_OPTIONS = ("area_x_m", "area_y_m", "dt_s", "horizon_steps", "detection_radius_m", "target_speed_m_s",
                    "poi_box_m", "target_entry")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="mav-sat-sitl",
        description="Multi-vehicle fake autopilot (PX4 or ArduPilot persona) with simulated rogue "
        "drones, ranging and ground truth, over MAVLink 2 on loopback UDP. See docs/sitl.md.",
        formatter_class=HelpFormatter,
    )
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-v info, -vv debug)")
    g = p.add_argument_group("sitl")
    names = add_dataclass_options(g, SitlConfig, triples={"area_origin": "LAT LON ALT"})
    sc = p.add_argument_group("scenario (mav_sat.learning.scenario.Scenario; N = --vehicles, M = --targets)")
    sc_names = add_dataclass_options(sc, Scenario, include=SCENARIO_OPTIONS)
    lim = p.add_argument_group("vehicle dynamics")
    lim_names = add_dataclass_options(lim, VehicleLimits)
    f = p.add_argument_group("faults")
    f.add_argument("--fault", action="append", default=[], metavar="KIND[@VEHICLE]:KEY=VAL,...",
                   help=f"faults on a link kind {LINK_KINDS}, optionally one vehicle (index from 0); keys: "
                   "loss, delay_ms (simulated), dup, corrupt (probabilities). Repeatable. "
                   "Example: --fault offboard@1:loss=0.2,delay_ms=50")
    f.add_argument("--kill-heartbeat", action="append", default=[], metavar="VEHICLE@TIME",
                   help="vehicle (index from 0) stops sending HEARTBEAT at simulated TIME s. Repeatable.")
    f.add_argument("--sensor-blackout", action="append", default=[], metavar="VEHICLE@START-END",
                   help="vehicle's ranging sensor sends nothing from START to END simulated s. Repeatable.")
    add_recording_args(p)  # --save / --rerun-connect / --recording-id / --no-blueprint (mav_sat.viz)
    p.set_defaults(_names=names, _lim_names=lim_names, _sc_names=sc_names)
    return p


def config_from_args(args: argparse.Namespace) -> SitlConfig:
    limits = VehicleLimits(**overrides_from_args(args, args._lim_names))
    kw: dict[str, Any] = overrides_from_args(args, args._names)
    return SitlConfig(limits=limits,
                      faults=tuple(parse_fault(t) for t in args.fault),
                      kill_heartbeat=tuple(parse_kill_heartbeat(t) for t in args.kill_heartbeat),
                      sensor_blackouts=tuple(parse_blackout(t) for t in args.sensor_blackout), **kw)


def _speedup_max_alias(argv: Sequence[str]) -> list[str]:
    """``--speedup max`` means ``--speedup 0`` (as fast as possible)."""
    out = list(argv)
    for i, a in enumerate(out):
        if a == "--speedup=max" or (a == "max" and i > 0 and out[i - 1] == "--speedup"):
            out[i] = "--speedup=0" if a.startswith("--") else "0"
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(attach_negative_values(_speedup_max_alias(sys.argv[1:] if argv is None else argv)))
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    return run_command("mav-sat-sitl", args.verbose, lambda: _run(args))


def record_and_stop_on_signals(stack: contextlib.ExitStack, args: argparse.Namespace, runner: Any) -> None:
    """Attach the flight recording the options ask for to ``runner.world`` and make SIGINT /
    SIGTERM call ``runner.stop``; both undone by ``stack`` (shared by ``python -m mav_sat.sitl`` and
    ``python -m mav_sat.sitl.realworld``)."""
    recorder = start(options_from_args(args))  # UsageError / VizUnavailable: UserErrors
    if recorder is not None:
        runner.world.recorder = recorder
        stack.callback(recorder.close)

    def on_signal(signum: int, _frame: Any) -> None:
        runner.stop(signal.Signals(signum).name)

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    stack.callback(lambda: [signal.signal(s, h) for s, h in old.items()])


def _run(args: argparse.Namespace) -> int:
    with user_values():  # the options' values: a refusal is the user's to fix
        cfg = config_from_args(args)
        scenario = Scenario(n_agents=cfg.vehicles, n_targets=cfg.targets,
                            **overrides_from_args(args, args._sc_names))
    if args.episodes is not None and cfg.episodes_file:
        raise UsageError("give either --episodes-file or --episodes/--seed, not both")
    if cfg.episodes_file:
        episodes = load_episodes_file(cfg.episodes_file, scenario)  # EpisodesFileError: a UserError
    else:
        episodes = sample_episodes(scenario, cfg.episodes, cfg.seed)

    from mav_sat.sitl.sim import Sitl  # after validation: keeps --help and bad arguments fast

    with contextlib.ExitStack() as stack:
        truth = stack.enter_context(open(cfg.truth, "w", encoding="utf-8")) if cfg.truth else None
        try:
            sim = Sitl(cfg, scenario, episodes, truth)
        except OSError as exc:  # a port in use: one line, exit 2 (see the module docstring)
            print(f"mav-sat-sitl: error: {one_line(exc)}", file=sys.stderr)
            return int(ExitCode.BAD_INPUT)
        stack.callback(sim.close)
        record_and_stop_on_signals(stack, args, sim)
        log.info("sitl: %d %s vehicle(s), speedup %s, %d episode(s)", cfg.vehicles, cfg.persona,
                 cfg.speedup, len(episodes))
        sim.run()
        summary = sim.summary()
    if cfg.json:
        print(json.dumps(summary), flush=True)
    else:
        rej = sum(sum(v["rejected"].values()) for v in summary["vehicles"])
        print(f"mav-sat-sitl: {summary['end_reason']}; sim {summary['sim_time_s']} s in wall "
              f"{summary['wall_time_s']} s (x{summary['speedup_achieved']}); episodes done "
              f"{summary['episodes_done']}; rejected messages {rej}; signature rejected "
              f"{summary['signature_rejected']}; ticks outside the area {sum(summary['outside_area_samples'])}; "
              f"handler exceptions {summary['handler_exceptions']}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
