"""The one mission runner: what every mission does, whatever flies it.

:func:`run` takes a :class:`Backend` (``mission.fake``: the project's fake autopilot, which is
also the world; ``mission.real``: real autopilots in a network namespace with the world on its
own) and

1. loads the policy (the backend checks it fits), resolves the episodes, scores them in the
   learning simulator and writes them to an episodes file that the world reads, so that both
   sides fly the same episodes by construction;
2. starts the backend's vehicles (nothing for the fake), the world (its argv made from a
   ``mav_sat.sitl.config.SitlConfig``: :func:`mav_sat.sitl.config.sitl_argv`), waits (bounded)
   for its truth header, then one ``mav-sat fly`` per vehicle, its argv made from a
   :class:`mav_sat.onboard.controller.ControllerConfig` (:func:`argv_from_dataclass`);
3. watches the truth file until every episode is flown, the world or a controller exits, the
   truth stops growing for the backend's ``stall_s`` (``stalled``), or a bound that only stops a
   hung mission; the backend's :meth:`Backend.during` injects its faults on the way;
4. lets the controllers land and exit, stops everything it started by PID (SIGTERM, a bounded
   wait, SIGKILL), merges the recording's parts with the simulator's and P1's runs, and returns
   the world's ground-truth F per episode beside the simulator's, with the backend's own figures.

The runner is the operator: every controller gets ``--arm`` (the world's team command carries
no arm order).

Imports: the standard library, numpy and ``mav_sat`` (the sitl's and the controller's
configuration dataclasses, not the processes, which run on their own).
"""

from __future__ import annotations

import logging
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from mav_sat._util.cli_options import argv_from_dataclass
from mav_sat.experiments.harness.mission.common import (
    Faults,
    _Proc,
    _record_sim_and_p1,
    _truth_episodes,
    _truth_started,
)

log = logging.getLogger(__name__)

#: What :meth:`Backend.during` tells the watch: carry on with the checks, skip them this round, or end.
During = Literal["", "wait", "end"]


@dataclass
class Mission:
    """One mission while it runs: what the runner made and started, for the backend's hooks."""

    policy: Any
    episodes: Any
    sim_f: np.ndarray
    work: Path
    deadline: float
    wall0: float
    procs: list[_Proc] = field(default_factory=list)
    ctls: list[_Proc] = field(default_factory=list)
    world: _Proc | None = None
    grew_at: float = 0.0
    stalled: bool = False
    note: str = ""
    exit_codes: dict[str, int] = field(default_factory=dict)
    fly_args: dict[int, list[str]] = field(default_factory=dict)

    @property
    def scenario(self) -> Any:
        return self.policy.scenario

    @property
    def truth(self) -> Path:
        return self.work / "truth.jsonl"

    @property
    def episodes_file(self) -> Path:
        return self.work / "episodes.json"

    def start_controller(self, i: int, name: str, prefix: list[str]) -> _Proc:
        """Start (or restart) controller ``i`` as ``name``; its log is ``fly<i>.log`` either way."""
        c = _Proc(name, self.fly_args[i], self.work / f"{name}.out", self.work / f"fly{i}.log", prefix=prefix or None)
        if i < len(self.ctls):
            self.ctls[i] = c
        else:
            self.ctls.append(c)
        self.procs.append(c)
        return c


class Backend:
    """What differs between missions: how the vehicles and the world start, the controllers'
    settings, the bounds, the faults and the figures of the result. Subclasses set the
    attributes and override the methods that do something."""

    #: The world process's name (its files ``<name>.out`` / ``.log``, its exit code's key).
    world_name = "world"
    workdir_prefix = "mav_sat_mission_"
    #: Wall seconds without new truth that end a mission as stalled, and whether they count only
    #: after the first episode was flown.
    stall_s = 300.0
    stall_after_first_episode = False
    world_up_s = 60.0
    stop_timeout_s = 15.0
    truth_label = "sitl truth"

    def __init__(self, cfg: Any) -> None:
        self.cfg = cfg

    # -- before anything starts --------------------------------------------------------------
    def load_policy(self) -> Any:
        """The policy, validated against the configuration (raise for anything wrong)."""
        raise NotImplementedError

    def prepare(self, m: Mission) -> None:
        """Once the episodes are known, before any argv is made (nothing by default)."""

    def deadline_s(self, scenario: Any, n_episodes: int) -> float:
        """The bound (wall s) that only stops a hung mission."""
        raise NotImplementedError

    def land_wait_s(self) -> float:
        """How long (wall s) the controllers get to land and exit after the episodes."""
        raise NotImplementedError

    def world_argv(self, m: Mission) -> list[str]:
        """The world's command line (without the recording's options)."""
        raise NotImplementedError

    def controller(self, m: Mission, i: int) -> dict[str, Any]:
        """Controller ``i``'s ControllerConfig fields beyond the runner's (policy, agent, team, go, json)."""
        raise NotImplementedError

    def extra_fly_args(self) -> tuple[str, ...]:
        return tuple(self.cfg.extra_fly_args)

    # -- while it runs -----------------------------------------------------------------------
    def start_vehicles(self, m: Mission) -> None:
        """Start the vehicles before the world (nothing: the fake's world is its vehicles)."""

    def world_prefix(self) -> list[str]:
        return []

    def controller_prefix(self, i: int) -> list[str]:
        return [a.replace("{agent}", str(i)) for a in self.cfg.controller_prefix]

    def during(self, m: Mission, done: list[dict[str, Any]]) -> During:
        """One round of the watch, before its checks: inject a fault (nothing by default)."""
        return ""

    def close(self, m: Mission) -> None:
        """After every process was stopped (also on an error): stop the vehicles."""

    # -- after -------------------------------------------------------------------------------
    def figures(self, m: Mission, world: dict[str, Any], controllers: list[dict[str, Any] | None]) -> dict[str, Any]:
        """The backend's own figures, added to the result."""
        raise NotImplementedError

    def head(self) -> dict[str, Any]:
        """The result's first keys (what flew)."""
        raise NotImplementedError


class _Recording:
    """A rerun recording in parts: each process saves its own under one recording id, the runner
    merges them and adds the only layout (flight + simulator + P1), so no part carries one."""

    def __init__(self, record: str | None, work: Path, n: int) -> None:
        self.record = record
        self.parts: list[Path] = []
        self.args: dict[str, list[str]] = {}
        self.rid = ""
        if not record:
            return
        from mav_sat.viz import RecordingOptions

        parts_dir = work / "rrd"
        world = RecordingOptions(save_path=Path(record), headless=True, blueprint=False).for_part("sitl", parts_dir)
        self.rid = world.recording_id or ""
        base = RecordingOptions(save_path=Path(record), headless=True, recording_id=self.rid, blueprint=False)
        self.args["sitl"] = world.cli_args()
        self.parts = [parts_dir / "sitl.rrd"]
        for i in range(n):
            self.args[f"uav_{i}"] = base.for_part(f"uav_{i}", parts_dir).cli_args()
            self.parts.append(parts_dir / f"uav_{i}.rrd")

    def merge(self, cfg: Any, m: Mission, truth_label: str) -> None:
        if not (self.parts and self.record):
            return
        sim_p1 = m.work / "rrd" / "zz_sim_p1.rrd"
        _record_sim_and_p1(cfg, m.policy, m.episodes, m.truth, sim_p1, self.rid, truth_label=truth_label)
        from mav_sat.viz import merge_recordings

        merge_recordings([p for p in self.parts if p.exists()] + [sim_p1], self.record)


def fly_argv(settings: Any, extra: tuple[str, ...] = ()) -> list[str]:
    """``mav-sat fly``'s command line for a ControllerConfig (the values that differ from the
    defaults), then ``extra`` (which win: argparse keeps an option's last value)."""
    return [sys.executable, "-m", "mav_sat.cli", "-v", "fly", *argv_from_dataclass(settings), *extra]


def faults_world_fields(faults: Faults, links: tuple[str, ...]) -> dict[str, Any]:
    """The SitlConfig fields of a mission's faults: the ranging imperfections, and the link
    faults on each of ``links``."""
    from mav_sat.sitl.config import FaultSpec

    spec = FaultSpec(loss=faults.loss, delay_ms=faults.delay_ms, dup=faults.dup, corrupt=faults.corrupt)
    return {"range_noise_m": faults.noise_m, "range_dropout": faults.dropout, "range_false_rate": faults.false_rate,
            "faults": tuple((kind, None, spec) for kind in links) if spec.active else ()}


def run(backend: Backend) -> dict[str, Any]:
    """Fly the mission (module docstring); returns the result."""
    from mav_sat.learning.episodes import resolve_episodes, save_episodes_file
    from mav_sat.learning.training import evaluate_policy
    from mav_sat.onboard.controller.config import ControllerConfig

    cfg = backend.cfg
    policy = backend.load_policy()
    episodes = resolve_episodes(policy.scenario, cfg.episodes, cfg.seed, cfg.episodes_file)
    work = Path(cfg.workdir or tempfile.mkdtemp(prefix=backend.workdir_prefix)).resolve()
    work.mkdir(parents=True, exist_ok=True)
    m = Mission(policy=policy, episodes=episodes, sim_f=evaluate_policy(policy, episodes), work=work,
                deadline=time.monotonic() + backend.deadline_s(policy.scenario, len(episodes)), wall0=time.monotonic())
    save_episodes_file(m.episodes_file, episodes)
    backend.prepare(m)
    rec = _Recording(cfg.record, work, cfg.vehicles)
    world_cmd = backend.world_argv(m) + rec.args.get("sitl", [])
    for i in range(cfg.vehicles):
        settings = ControllerConfig(policy=str(Path(cfg.policy).resolve()), agent=i, vehicles=cfg.vehicles,
                                    targets=policy.scenario.n_targets, json=True,
                                    arm=True,  # the runner is the operator: it gives the go
                                    **backend.controller(m, i))
        m.fly_args[i] = fly_argv(settings, backend.extra_fly_args()) + rec.args.get(f"uav_{i}", [])
    try:
        backend.start_vehicles(m)
        m.world = _Proc(backend.world_name, world_cmd, work / f"{backend.world_name}.out",
                        work / f"{backend.world_name}.log", prefix=backend.world_prefix() or None)
        m.procs.append(m.world)
        _wait_world_up(m, backend)
        for i in range(cfg.vehicles):
            m.start_controller(i, f"fly{i}", backend.controller_prefix(i))
        _watch(m, backend)
        # the controllers land and exit by themselves after the world's "all done"
        land_deadline = time.monotonic() + backend.land_wait_s()
        while time.monotonic() < land_deadline and any(c.alive() for c in m.ctls):
            time.sleep(0.1)
    finally:
        for c in reversed(m.procs):
            m.exit_codes[c.name] = c.stop(signal.SIGTERM, backend.stop_timeout_s)
        backend.close(m)
    wall = time.monotonic() - m.wall0
    rec.merge(cfg, m, backend.truth_label)
    return _result(m, backend, wall)


def _wait_world_up(m: Mission, backend: Backend) -> None:
    """Running (its truth header is written once its sockets are bound and its loop starts) or
    gone, however slowly a busy host starts the process: a bounded wait, not a fixed sleep."""
    assert m.world is not None
    up_deadline = time.monotonic() + backend.world_up_s
    while m.world.alive() and time.monotonic() < up_deadline and not _truth_started(m.truth):
        time.sleep(0.05)
    if not m.world.alive():  # e.g. a port already taken: say so instead of waiting for nothing
        code = m.world.stop()
        tail = (m.work / f"{backend.world_name}.log").read_text(errors="replace")[-800:]
        raise RuntimeError(f"the {backend.world_name} exited at once (code {code}): {tail}")


def _watch(m: Mission, backend: Backend) -> None:
    """Until every episode is flown, the world or a controller exits, the truth stalls or the
    hang bound passes (``m.note`` says which but the first)."""
    assert m.world is not None
    n_ep = len(m.episodes)
    size, m.grew_at = -1, time.monotonic()
    while time.monotonic() < m.deadline:
        done = _truth_episodes(m.truth)
        step = backend.during(m, done)
        if step == "end":
            break
        if step == "wait":
            time.sleep(0.2)
            continue
        if len(done) >= n_ep:
            break
        if not m.world.alive():
            m.note = f"the {backend.world_name} exited early"
            break
        if any(not c.alive() for c in m.ctls):
            m.note = f"a controller exited early: {[c.name for c in m.ctls if not c.alive()]}"
            log.warning(m.note)
            break
        now_size = m.truth.stat().st_size if m.truth.exists() else 0
        if now_size != size:
            size, m.grew_at = now_size, time.monotonic()
        elif (done or not backend.stall_after_first_episode) and time.monotonic() - m.grew_at > backend.stall_s:
            m.stalled = True  # e.g. a vehicle left offboard: the world waits for it to be ready
            log.warning("the mission stalled: no ground truth for %.0f s after %d episode(s)", backend.stall_s,
                        len(done))
            break
        time.sleep(0.2)
    else:
        m.note = "deadline reached"


def _result(m: Mission, backend: Backend, wall: float) -> dict[str, Any]:
    """The world's truth scored beside the simulator, the safety figures, the backend's own."""
    world = (m.world.last_json() if m.world is not None else None) or {}
    by_ep = {d["episode"]: d["F"] for d in _truth_episodes(m.truth)}
    per_episode: list[dict[str, Any]] = [{"episode": e, "sitl_f": by_ep.get(e), "sim_f": float(m.sim_f[e])}
                                         for e in range(len(m.episodes))]
    flown = [r for r in per_episode if r["sitl_f"] is not None]
    flight_mean = float(np.mean([r["sitl_f"] for r in flown])) if flown else None
    sim_flown = float(np.mean([r["sim_f"] for r in flown])) if flown else None
    controllers = [c.last_json() for c in m.ctls]
    # the world's truth: ticks (the fake) or reports (real firmware) outside the area per vehicle,
    # and exceptions raised while it handled a message (None when it left no summary: a crash, not a zero)
    outside = world.get("outside_area_samples")
    return {
        **backend.head(), "faults": backend.cfg.faults.__dict__, "episodes": len(m.episodes),
        "episodes_flown": len(flown), "sitl_mean_f": flight_mean, "sim_mean_f": float(np.mean(m.sim_f)),
        "sim_mean_f_flown": sim_flown,
        "ratio": (flight_mean / sim_flown) if flight_mean is not None and sim_flown else None,
        "per_episode": per_episode,
        "outside_area_samples": None if outside is None else int(sum(outside)),
        "outside_area_samples_per_vehicle": outside, "outside_area_max_m": world.get("outside_area_max_m"),
        "handler_exceptions": world.get("handler_exceptions"),
        **backend.figures(m, world, controllers),
        "controllers": controllers, "exit_codes": m.exit_codes, "stalled": m.stalled,
        "wall_time_s": round(wall, 2), "workdir": str(m.work),
    }
