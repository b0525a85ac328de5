"""``mav-sat fly``: the onboard controller of one companion computer.

Options are generated from :class:`mav_sat.onboard.controller.ControllerConfig`; ``--config FILE``
reads a TOML file first and flags override it. The policy must match the controller's
configuration (team size, targets, action set) or the controller refuses to fly and says why.
SIGINT / SIGTERM make it return home and land before it exits (also while it connects, takes
off or returns).

Exit codes (mav_sat.errors.ExitCode): 0 the flight ended as asked (done, ``--steps`` reached, a
signal); 2 bad input (an option, the policy, a connection string), nothing started; 3 the
controller stopped commanding because someone else took the vehicle (a flight mode it did not
command, or a failsafe it did not resume from): it never re-arms or fights a pilot; 4 no vehicle
(no HEARTBEAT within ``--connect-timeout-s``), the link to it lost mid-flight (the vehicle left to
the failsafe), or a command it never answered (the summary's ``error`` says which); 5 a
pre-flight check refused before arming (one line on stderr, and the summary's ``error``;
docs/deploy.md lists the checks), or the autopilot refused to arm for ``--arm-retry-s``.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # types only: the command imports these when it runs, so start-up stays light
    from mav_sat.onboard.controller.config import ControllerConfig
    from mav_sat.onboard.controller.loop import FlightController
    from mav_sat.policy import Policy
    from mav_sat.viz.recorder import Recorder

HELP = "fly a policy on one MAVLink vehicle (the onboard controller of one companion computer)"

log = logging.getLogger("mav_sat.fly")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mav_sat._util.cli_options import add_dataclass_options
    from mav_sat.onboard.controller.config import ControllerConfig

    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help="TOML file of controller settings (field names; flags override it)")
    names = add_dataclass_options(p, ControllerConfig, triples={"area_origin": "LAT LON ALT"})
    p.set_defaults(_fly_names=names)
    from mav_sat.viz import add_recording_args

    add_recording_args(p)


def load_key(path: str) -> bytes:
    from mav_sat._util.signing import load_signing_key

    return load_signing_key(path)


def config_from_args(args: argparse.Namespace) -> ControllerConfig:
    from mav_sat._util.cli_options import overrides_from_args
    from mav_sat.errors import UsageError, user_values
    from mav_sat.onboard.controller.config import ControllerConfig, load_toml

    with user_values():
        base: dict[str, Any] = load_toml(args.config) if args.config else {}
        cfg = ControllerConfig.from_mapping(base, source=str(args.config or "defaults"))
        cfg = cfg.replace(**overrides_from_args(args, args._fly_names))
    if not cfg.policy:
        raise UsageError("no policy: give --policy FILE (or policy = \"...\" in the --config file)")
    return cfg


def load_checked_policy(cfg: ControllerConfig) -> Policy:
    """The policy, refused (PolicyError, a UserError) unless it fits the configuration."""
    from dataclasses import replace

    from mav_sat.learning.scenario import Scenario
    from mav_sat.policy import PolicyError, load_policy

    actions = tuple(a.strip() for a in cfg.actions.split(",") if a.strip()) or Scenario().action_names
    policy = load_policy(cfg.policy, expect_actions=actions)
    if cfg.vehicles:
        # the team size (and target count) must match; the rest of the scenario (area, entry of the
        # targets, ...) is the policy's own, which the controller flies (geofence, tracker, steps)
        expect = replace(policy.scenario, n_agents=cfg.vehicles, n_targets=cfg.targets or policy.scenario.n_targets)
        if policy.scenario != expect:
            diff = "; ".join(policy.scenario.mismatch(expect))
            raise PolicyError(f"policy file {cfg.policy} was trained for another scenario (policy != expected: {diff})")
    if cfg.targets and policy.scenario.n_targets != cfg.targets:
        raise PolicyError(f"policy {cfg.policy} is for {policy.scenario.n_targets} targets, "
                          f"the controller is configured for {cfg.targets}")
    if not cfg.agent < policy.n_agents:
        raise PolicyError(f"policy {cfg.policy} has a team of {policy.n_agents} agents (0.."
                          f"{policy.n_agents - 1}); this controller is agent {cfg.agent}")
    return policy


def build_controller(cfg: ControllerConfig, recorder: Recorder | None = None) -> FlightController:
    from mav_sat.onboard.controller.loop import FlightController
    from mav_sat.onboard.link import open_link

    policy = load_checked_policy(cfg)
    key = load_key(cfg.signing_key) if cfg.signing_key else None
    extra = {"accept_unsigned": True} if cfg.accept_unsigned else {}
    link = open_link(cfg.backend, cfg.autopilot_url, sysid=cfg.link_sysid, flavour=cfg.flavour or None,
                     signing_key=key, **extra)
    ranging = None
    if cfg.ranging_url:  # a separate ranging link
        from mav_sat.onboard.link.pymavlink_link import PymavlinkLink

        ranging = PymavlinkLink(cfg.ranging_url, cfg.link_sysid, signing_key=key, accept_unsigned=cfg.accept_unsigned)
    return FlightController(cfg, policy, link, ranging_link=ranging, signing_key=key, recorder=recorder)


def run(args: argparse.Namespace) -> int:
    from mav_sat.errors import ExitCode, PreflightRefused, UsageError, one_line
    from mav_sat.onboard.link.base import CommandRefused, LinkError
    from mav_sat.viz import options_from_args, start

    cfg = config_from_args(args)
    # the handler first: a signal while the policy loads still ends the flight cleanly
    stop: dict[str, Any] = {"why": "", "ctl": None}

    def on_signal(signum: int, _frame: Any) -> None:
        stop["why"] = signal.Signals(signum).name
        if stop["ctl"] is not None:
            stop["ctl"].stop_requested = stop["why"]

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    recorder = None
    try:
        recorder = start(options_from_args(args))  # None unless --save/--rerun-connect: rerun never imported
        ctl = build_controller(cfg, recorder)
    except BaseException as exc:
        for s, h in old.items():
            signal.signal(s, h)
        if recorder is not None:
            recorder.close()
        if isinstance(exc, LinkError):  # a connection string that cannot be opened (bad URL, busy port)
            raise UsageError(str(exc)) from exc
        raise
    stop["ctl"] = ctl
    ctl.stop_requested = stop["why"]
    refused: PreflightRefused | None = None
    try:
        summary = ctl.run()
        code = int(summary["exit_code"])  # 3: the vehicle was left to a pilot or its failsafe
    except PreflightRefused as exc:  # never armed: the summary says why, run_command prints it and exits 5
        refused = exc
        summary = ctl.summary()
        summary["error"] = one_line(exc)
        code = summary["exit_code"] = int(exc.exit_code)
    except LinkError as exc:
        log.error("%s", exc)
        summary = ctl.summary()
        summary["error"] = str(exc)
        arm_refused = isinstance(exc, CommandRefused) and exc.what == "arming"  # the autopilot's pre-arm checks
        code = summary["exit_code"] = int(ExitCode.PREFLIGHT_REFUSED if arm_refused else ExitCode.NO_VEHICLE)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        if recorder is not None:
            recorder.close()
    if cfg.json:
        print(json.dumps(summary), flush=True)
    else:
        print(f"mav-sat fly: vehicle {cfg.sysid}: {summary['steps_flown']} steps, "
              f"{summary['setpoints_sent']} setpoints, {summary['geofence_clamps']} geofence clamps, "
              f"failsafe events {summary['failsafe_events'] or 'none'}"
              + (f"; error: {summary['error']}" if "error" in summary else ""), flush=True)
    if refused is not None:
        raise refused
    return code
