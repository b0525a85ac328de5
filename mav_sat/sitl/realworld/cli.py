"""The command line of the world around real autopilots (``python -m mav_sat.sitl.realworld``).

Options are generated from the ``mav_sat.sitl.config.SitlConfig`` fields the world uses (readiness,
swarm ports, ranging imperfections, area origin, homes) plus where the autopilots are
(``--firmware``, ``--instances``, ``--speedup``), the companions' ranging links
(``--ranging-port-base``) and faults of the ``ranging`` and ``swarm`` links. SIGINT / SIGTERM
stop it cleanly; ``--json`` prints the summary as JSON. Exit 0; 2 on bad arguments and when a
socket cannot be bound (a port in use); 1 for a bug, with its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import sys
from collections.abc import Sequence
from typing import Any

from mav_sat._util.cli_options import HelpFormatter, add_dataclass_options, attach_negative_values, overrides_from_args
from mav_sat.errors import UsageError, run_command, user_values
from mav_sat.learning.episodes import load_episodes_file, sample_episodes
from mav_sat.learning.scenario import Scenario
from mav_sat.sitl.__main__ import record_and_stop_on_signals
from mav_sat.sitl.config import STACKS, PersonaName, SitlConfig, Stack, parse_blackout, parse_fault
from mav_sat.viz.options import add_recording_args

log = logging.getLogger("mav_sat.sitl.realworld")

#: The SitlConfig fields the world around real autopilots uses.
WORLD_FIELDS = ("vehicles", "seed", "episodes", "episodes_file", "targets", "truth", "flight_alt_m", "ready_tol_m",
                "exit_when_done", "duration_s", "host", "swarm_port_base", "swarm_hub_port", "area_origin",
                "home_spread_m", "alt_layer_m", "horizontal_separation_m", "physics_dt_s", "ranging_rate_hz",
                "range_noise_m", "range_dropout", "range_false_rate", "fault_seed", "json")
STACK_PERSONA: dict[Stack, PersonaName] = {"px4-sih": "px4", "arducopter": "ardupilot"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m mav_sat.sitl.realworld",
        description="The world around real autopilots (PX4 SIH, ArduCopter SITL): rogue drones, LiDAR "
        "returns on each companion's ranging link, the swarm relay, team starts and the truth from "
        "the autopilots' own telemetry. See docs/sitl.md.",
        formatter_class=HelpFormatter)
    p.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-v info, -vv debug)")
    a = p.add_argument_group("autopilots")
    a.add_argument("--firmware", required=True, choices=STACKS,
                   help="which real firmware runs: px4-sih (PX4 SIH) or arducopter (ArduCopter SITL)")
    a.add_argument("--instances", required=True, metavar="I,J,...",
                   help="each vehicle's instance number, in vehicle order (sysid = vehicle index + 1)")
    a.add_argument("--speedup", type=float, default=1.0,
                   help="simulated seconds per wall second: the autopilots' simulation speed-up "
                   "(PX4_SIM_SPEED_FACTOR, ArduCopter --speedup); the world's clock runs as fast (default: 1.0)")
    a.add_argument("--gcs-port", type=int, default=14550, help="PX4's ground-station port (default: 14550)")
    a.add_argument("--homes-m", default="", metavar="'X,Y X,Y ...'",
                   help="each vehicle's home in the area frame (m), for the truth header; empty (the default): "
                   "the fake's rule (--home-spread-m along x through the agent start)")
    a.add_argument("--ranging-port-base", type=int, default=14800,
                   help="companion i's ranging link listens on UDP host:base+i (default: 14800)")
    g = p.add_argument_group("world")
    names = add_dataclass_options(g, SitlConfig, include=WORLD_FIELDS, triples={"area_origin": "LAT LON ALT"})
    f = p.add_argument_group("faults")
    f.add_argument("--fault", action="append", default=[], metavar="KIND[@VEHICLE]:KEY=VAL,...",
                   help="faults on the ranging or swarm links (as python -m mav_sat.sitl --fault). Repeatable.")
    f.add_argument("--sensor-blackout", action="append", default=[], metavar="VEHICLE@START-END",
                   help="vehicle's ranging sensor sends nothing from START to END world s. Repeatable.")
    add_recording_args(p)
    p.set_defaults(_names=names)
    return p


def _instances(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise UsageError(f"--instances must be comma-separated numbers, got {text!r}") from None


def _homes(text: str) -> list[tuple[float, float]] | None:
    if not text.strip():
        return None
    try:
        return [(float(a), float(b)) for a, b in (item.split(",") for item in text.split())]
    except ValueError:
        raise UsageError(f"--homes-m must be 'X,Y X,Y ...' (m), got {text!r}") from None


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(attach_negative_values(sys.argv[1:] if argv is None else argv))
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from mav_sat.sitl.realworld.runner import Autopilots, RealWorld

    # a socket that cannot be bound (a port in use) is bad input, exit 2 (module docstring)
    return run_command("mav_sat.sitl.realworld", args.verbose, lambda: _run(args, Autopilots, RealWorld))


def _run(args: argparse.Namespace, Autopilots: Any, RealWorld: Any) -> int:  # noqa: N803 (classes)
    with user_values():  # the options' values: a refusal is the user's to fix
        faults = tuple(parse_fault(t) for t in args.fault)
        for kind, _, _ in faults:
            if kind not in ("ranging", "swarm"):
                raise UsageError(f"--fault {kind}: around real autopilots only the ranging and swarm links "
                                 "are the world's")
        cfg = SitlConfig(persona=STACK_PERSONA[args.firmware], faults=faults,
                         sensor_blackouts=tuple(parse_blackout(t) for t in args.sensor_blackout),
                         **overrides_from_args(args, args._names))
        aps = Autopilots(args.firmware, _instances(args.instances), args.speedup, args.gcs_port)
        if args.episodes is not None and cfg.episodes_file:
            raise UsageError("give either --episodes-file or --episodes/--seed, not both")
        scenario = Scenario(n_agents=cfg.vehicles, n_targets=cfg.targets)
    episodes = (load_episodes_file(cfg.episodes_file, scenario) if cfg.episodes_file  # EpisodesFileError: a UserError
                else sample_episodes(scenario, cfg.episodes, cfg.seed))
    with contextlib.ExitStack() as stack:
        truth = stack.enter_context(open(cfg.truth, "w", encoding="utf-8")) if cfg.truth else None
        with user_values():  # the world's refusals of its options (homes, ports)
            world = RealWorld(cfg, aps, scenario, episodes, truth, args.ranging_port_base, _homes(args.homes_m))
        stack.callback(world.close)
        record_and_stop_on_signals(stack, args, world)
        world.run()
        summary = world.summary()
    if cfg.json:
        print(json.dumps(summary), flush=True)
    else:
        print(f"mav_sat.sitl.realworld: {summary['end_reason']}; episodes done {summary['episodes_done']}; reported "
              f"positions outside the area {sum(summary['outside_area_samples'])}; min separation "
              f"{summary['min_separation_m']} m; handler exceptions {summary['handler_exceptions']}", flush=True)
    return 0
