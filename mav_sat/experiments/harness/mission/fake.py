"""The fake's backend of the mission runner (``mission.runner``): the sitl is the vehicles and the world.

``run_mission(MissionConfig(...))`` starts ``python -m mav_sat.sitl`` and one ``mav-sat fly``
process per vehicle (each its own process, as on real companion computers) through
:func:`mav_sat.experiments.harness.mission.runner.run`, and returns the sitl's ground-truth F per
episode beside the simulator's F for the same episodes and policy
(``mav_sat.learning.training.evaluate_policy``). What is the fake's alone: the ports (a block
of 50 from ``port_base``), signing, the persona, the controllers' backend, a controller killed
and restarted, and the sitl's own counts.

Safety figures come from the sitl, not from the code they check: ``outside_area_samples`` is
the number of physics ticks (summed over vehicles) a vehicle's TRUE position was outside the
area, ``handler_exceptions`` the exceptions the sitl raised while handling a message (a bug of
the fake); both are None when the sitl left no summary. ``setpoints_outside_fence`` is the
controllers' own count of setpoints their last gate refused, kept for comparison. A mission
whose ground truth stops growing for ``STALL_S`` of wall time (the world waits for a vehicle
that will never be ready) ends early with ``stalled`` true.

Faults (``--faults``): ``noise=SIGMA_M`` (range noise), ``loss=P`` and ``delay_ms=D`` (on
every vehicle's offboard, ranging and swarm links, simulated ms), ``dup=P``, ``corrupt=P``,
``dropout=P`` (missed returns), ``false=P`` (false returns per sector),
``kill=AGENT@EPISODE`` (SIGKILL that controller mid-episode, restart it shortly after). The
restarted controller never takes its airborne vehicle back by itself (the autopilot left
OFFBOARD / GUIDED when the setpoints stopped): the runner then plays the operator and hands it
back, switching it to OFFBOARD / GUIDED on the sitl's ground-station link once the controller
says it waits for that (:func:`_hand_back`); ``restarted`` records whether it did.

Imports: the standard library and ``mav_sat`` (of the sitl its configuration only: it is a process here).
"""

from __future__ import annotations

import logging
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mav_sat._util.validate import requirement
from mav_sat.experiments.harness.mission.common import (
    Faults,
    MissionTeam,
    _Proc,
    _truth_current_episode,
    parse_faults,
)
from mav_sat.experiments.harness.mission.runner import Backend, During, Mission, faults_world_fields, run
from mav_sat.sitl.config import SitlConfig, sitl_argv

log = logging.getLogger(__name__)

#: The sitl's default --area-origin (SitlConfig.area_origin).
SITL_AREA_ORIGIN = SitlConfig.area_origin

__all__ = ["MissionConfig", "Faults", "parse_faults", "run_mission"]

#: Wall seconds without a new ground-truth line after which a mission counts as stalled (the
#: world waits for every vehicle to be ready; one that will never be, e.g. dropped out of
#: offboard, would hold the mission until its deadline).
STALL_S = 300.0
#: The scenario fields the sitl is told where the policy's differ from the paper's (the targets
#: come from the episodes file).
SCENARIO_FIELDS = ("area_x_m", "area_y_m", "dt_s", "horizon_steps", "detection_radius_m", "target_speed_m_s")


@dataclass(frozen=True)
class MissionConfig(MissionTeam):
    """One mission on the fake: the team and its episodes (:class:`MissionTeam`), and

    Attributes:
        speedup: sitl speed-up (simulated s per wall s).
        autopilot: sitl persona, px4 or ardupilot.
        backend: controllers' link backend, pymavlink or mavsdk.
        faults: injected faults.
        port_base: first of a block of 50 UDP ports used by this mission (0: PX4 defaults).
        signing_key: key file for the sitl and the controllers (MAVLink 2 signing).
        controller_signing_key: key file for the controllers only (default: signing_key);
            a different one makes them refuse to fly.
        workdir: where logs, truth and the episodes file go (default: a temporary folder).
        extra_fly_args: more ``mav-sat fly`` arguments for every controller.
        extra_sitl_args: more ``python -m mav_sat.sitl`` arguments.
        horizontal_separation_m: the team's horizontal separation, given to the sitl's world
            and to every controller (None: both defaults, which agree; 0: off).
    """

    speedup: float = 5.0
    autopilot: str = "px4"
    backend: str = "pymavlink"
    faults: Faults = field(default_factory=Faults)
    port_base: int = 0
    signing_key: str = ""
    controller_signing_key: str | None = None
    workdir: str | None = None
    extra_fly_args: tuple[str, ...] = ()
    extra_sitl_args: tuple[str, ...] = ()
    controller_prefix: tuple[str, ...] = ()
    """A command each controller is started through, which execs it (its PID stays the
    controller's): e.g. ``taskset -c 1`` to hold every controller to one shared core
    (tools/bench_load.py); ``{agent}`` in it becomes the agent's index."""
    horizontal_separation_m: float | None = None
    record: str | None = None
    """Rerun recording to write (``.rrd``): the sitl's ground truth, every controller's beliefs,
    and the simulator and P1 on the same episodes, merged into one recording."""

    @property
    def speed(self) -> float:
        return self.speedup

    def __post_init__(self) -> None:  # the messages name the options of ``mav-sat mission``
        super().__post_init__()
        need = requirement()
        need(self.autopilot in ("px4", "ardupilot"), f"--autopilot must be px4 or ardupilot, got {self.autopilot!r}")
        need(not (self.port_base and self.vehicles > 10),
             "--port-base layouts hold at most 10 vehicles; use the PX4 defaults (0)")


def _ports(base: int) -> dict[str, int]:
    if base == 0:
        return {"offboard": 14540, "autopilot": 14580, "gcs": 14550, "gcs_local": 18570, "hub": 14699,
                "swarm": 14700}
    return {"offboard": base, "autopilot": base + 10, "gcs": base + 20, "gcs_local": base + 21,
            "hub": base + 29, "swarm": base + 30}


def sitl_scenario_argv(sc: Any) -> list[str]:
    """The sitl's scenario options where the policy's scenario is not the paper's (area, horizon, ...),
    so the world scores the scenario the controllers fly."""
    from mav_sat._util.cli_options import argv_from_dataclass

    return argv_from_dataclass(sc, include=SCENARIO_FIELDS)


def _resolved(path: str) -> str:
    return str(Path(path).resolve()) if path else ""


#: The operator's hand-back waits at most this long (wall s) for the restarted controller.
HAND_BACK_WAIT_S = 120.0


def _hand_back(log_path: Path, offset: int, gcs_port: int, sysid: int, autopilot: str, signing_key: str,
               ctl: _Proc) -> bool:
    """The operator's hand-back after a restart: once the controller's log (from ``offset`` on)
    says it waits for the operator, switch vehicle ``sysid`` to OFFBOARD (PX4) / GUIDED
    (ArduPilot) with DO_SET_MODE on the sitl's ground-station link (``gcs_port``), until the
    controller says it was handed over. Bounded (``HAND_BACK_WAIT_S``); returns whether it was."""
    from mav_sat._util.signing import load_signing_key
    from mav_sat.onboard.link.pymavlink_link import mavlink2_connection

    def said(text: str) -> bool:
        try:
            with open(log_path, errors="replace") as fh:
                fh.seek(offset)
                return text in fh.read()
        except OSError:
            return False

    deadline = time.monotonic() + HAND_BACK_WAIT_S
    while time.monotonic() < deadline and ctl.alive() and not said("waiting for the operator"):
        if said("handed over by the operator"):  # still in OFFBOARD / GUIDED when it came back
            return True
        time.sleep(0.1)
    if not said("waiting for the operator"):
        return said("handed over by the operator")
    key = load_signing_key(signing_key) if signing_key else None
    gcs = mavlink2_connection(f"udpin:127.0.0.1:{gcs_port}", 245, 190, key, autoreconnect=False)
    try:
        mode = (1, 4, 0) if autopilot == "ardupilot" else (1, 6, 0)  # GUIDED / PX4 main mode OFFBOARD
        while time.monotonic() < deadline and ctl.alive() and not said("handed over by the operator"):
            if gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5) is not None:  # the sitl's address
                gcs.mav.command_long_send(sysid, 1, 176, 0, *mode, 0, 0, 0, 0)
            time.sleep(0.5)
    finally:
        gcs.close()
    return said("handed over by the operator")


class FakeBackend(Backend):
    """The sitl as vehicles and world, on a block of ports; a controller killed and restarted."""

    world_name = "sitl"
    stall_s = STALL_S
    world_up_s = 120.0

    def __init__(self, cfg: MissionConfig) -> None:
        super().__init__(cfg)
        self.cfg: MissionConfig = cfg
        self.ports = _ports(cfg.port_base)
        self.restarted: list[dict[str, Any]] = []
        self.killed = False

    def load_policy(self) -> Any:
        from mav_sat.policy import PolicyError, load_policy

        cfg = self.cfg
        policy = load_policy(cfg.policy)
        if policy.scenario.n_agents != cfg.vehicles:
            raise PolicyError(f"policy file {cfg.policy} was trained for another scenario (policy != expected: "
                              f"n_agents: {policy.scenario.n_agents} != {cfg.vehicles})")
        return policy

    def deadline_s(self, scenario: Any, n_episodes: int) -> float:
        # three times an episode's wall time at the requested speed-up, which a busy host may not reach
        t_ep_wall = (scenario.horizon_steps * scenario.dt_s + 15.0) / self.cfg.speedup + 5.0
        return 60.0 + 3.0 * n_episodes * t_ep_wall

    def land_wait_s(self) -> float:
        return 3.0 * (30.0 / self.cfg.speedup + 15.0)

    def world_argv(self, m: Mission) -> list[str]:
        cfg, p = self.cfg, self.ports
        world = SitlConfig(
            vehicles=cfg.vehicles, persona=cfg.autopilot, speedup=cfg.speedup,  # type: ignore[arg-type]
            episodes_file=str(m.episodes_file), truth=str(m.truth), targets=m.scenario.n_targets, json=True,
            offboard_port_base=p["offboard"], autopilot_port_base=p["autopilot"], gcs_port=p["gcs"],
            gcs_local_port=p["gcs_local"], swarm_hub_port=p["hub"], swarm_port_base=p["swarm"],
            signing_key=_resolved(cfg.signing_key), **self._separation(),
            **faults_world_fields(cfg.faults, ("offboard", "ranging", "swarm")))
        return [sys.executable, "-m", "mav_sat.sitl", *sitl_argv(world), *sitl_scenario_argv(m.scenario),
                *cfg.extra_sitl_args]

    def _separation(self) -> dict[str, Any]:
        """The team's horizontal separation, the same for the world's start slots and the
        controllers' guard (none: both defaults, which agree)."""
        sep = self.cfg.horizontal_separation_m
        return {} if sep is None else {"horizontal_separation_m": float(sep)}

    def _area_origin(self) -> str:
        """The sitl's area origin, which the team shares (its default unless the sitl is told another)."""
        extra = list(self.cfg.extra_sitl_args)
        return extra[extra.index("--area-origin") + 1] if "--area-origin" in extra[:-1] else SITL_AREA_ORIGIN

    def controller(self, m: Mission, i: int) -> dict[str, Any]:
        cfg = self.cfg
        key = cfg.signing_key if cfg.controller_signing_key is None else cfg.controller_signing_key
        return {"backend": cfg.backend, "flavour": cfg.autopilot, "offboard_port_base": self.ports["offboard"],
                "swarm_port_base": self.ports["swarm"], "area_origin": self._area_origin(),
                "signing_key": _resolved(key), **self._separation()}

    def during(self, m: Mission, done: list[dict[str, Any]]) -> During:
        """``kill=AGENT@EPISODE``: SIGKILL that controller a third into the episode, restart it and
        hand its vehicle back as the operator (the hang bound does not count the wait for that)."""
        if self.cfg.faults.kill is None or self.killed or len(done) >= len(m.episodes):
            return ""
        agent, ep = self.cfg.faults.kill
        cur = _truth_current_episode(m.truth)
        if cur is None or cur[0] != ep or cur[1] < m.scenario.horizon_steps // 3:
            return ""
        log.info("killing controller %d in episode %d step %d", agent, *cur)
        m.ctls[agent].stop(signal.SIGKILL)
        log_path = m.work / f"fly{agent}.log"
        log_at = log_path.stat().st_size
        self.restarted.append({"agent": agent, "killed_in": list(cur), "summary_before": None, "handed_back": False})
        time.sleep(min(2.0, 3.0 / self.cfg.speedup + 0.3))
        c = m.start_controller(agent, f"fly{agent}b", [])
        self.killed = True
        waited = time.monotonic()
        self.restarted[-1]["handed_back"] = _hand_back(log_path, log_at, self.ports["gcs"], agent + 1,
                                                       self.cfg.autopilot, self.cfg.signing_key, c)
        m.deadline += time.monotonic() - waited
        m.grew_at = time.monotonic()
        return ""

    def head(self) -> dict[str, Any]:
        cfg = self.cfg
        return {"vehicles": cfg.vehicles, "policy": str(cfg.policy), "autopilot": cfg.autopilot,
                "backend": cfg.backend, "speedup": cfg.speedup}

    def figures(self, m: Mission, world: dict[str, Any], controllers: list[dict[str, Any] | None]) -> dict[str, Any]:
        rejected: dict[str, int] = {}
        for v in world.get("vehicles", []):
            for k, n in v.get("rejected", {}).items():
                rejected[k] = rejected.get(k, 0) + n
        return {
            # the sitl's truth: the smallest horizontal distance between two airborne vehicles
            "min_horizontal_m": world.get("min_horizontal_m"), "min_horizontal_at": world.get("min_horizontal_at"),
            "min_horizontal_by_state_m": world.get("min_horizontal_by_state_m"),
            # the controllers' own count of setpoints their last gate refused (zero by construction)
            "setpoints_outside_fence": sum((s or {}).get("setpoints_outside_fence", 0) for s in controllers),
            "sitl_rejected": rejected, "sitl_signature_rejected": world.get("signature_rejected"),
            "sitl_vehicles": world.get("vehicles"), "restarted": self.restarted}


def run_mission(cfg: MissionConfig) -> dict[str, Any]:
    """Fly the mission on the fake; returns the result (see module docstring)."""
    return run(FakeBackend(cfg))
