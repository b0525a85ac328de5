"""The world: rogue drones, ground-truth scoring and the episode protocol.

Targets move by ``mav_sat.learning.scenario.target_positions(scenario, starts, pois, t)`` continuously
in simulated time, ``t`` counted from the episode start (targets wait at their start points
before it, and are reset to the next episode's starts after it).

Scoring is the learning env's, unchanged: at step ``k = 1..T``, at simulated time
``start + k dt_s``, ``det = mav_sat.learning.rewards.detection_matrix(vehicles_xy, targets_xy, R0)``
on the vehicles' true horizontal positions and ``F_k = global_reward(det)``.

Episode protocol (docs/sitl.md): episode ``e`` is scheduled when every vehicle is ready
(armed, airborne, within ``ready_tol_m`` of its slot of the agent start horizontally and of
its layer ``flight_alt_m + i alt_layer_m`` vertically, in offboard/guided; vehicle ``i`` of ``N``'s
slot is ``start + r (cos(2 pi i / N), sin(2 pi i / N))``, ``r = (sep + 0.5 m) / (2 sin(pi / N))``,
``sep`` = ``horizontal_separation_m``, the start itself for ``N = 1`` or ``sep = 0``: the
controller's ``mav_sat.onboard.controller.separation``, from its description); it starts at the
next whole simulated second + 1 s. It is announced as a ground station would, with the team
command (``COMMAND_INT`` 31010 from 255/190 on every companion's swarm link: episode ``e``, START,
start time in the vehicles' UNIX time, i.e. the sitl clock's; see docs/sitl.md) at 1 Hz from
scheduling to the end, then END ``e`` at 1 Hz until the next episode is scheduled, and after the
last one END -1 ("all done") at 1 Hz. The older ``NAMED_VALUE_INT EP_START`` (value ``e``,
time_boot_ms = start) / ``EP_END`` go out alongside, on every link.

The command's numbers are written here from the format's description, not imported from the
controller, so that a mistake in one is not cancelled by the same mistake in the other.

Geofence truth: after every physics tick the world checks each vehicle's true horizontal
position against the area ``0 <= x <= area_x_m, 0 <= y <= area_y_m`` (boundary inside) and
counts the ticks it was outside (``outside_area_samples``, per vehicle, the whole run: takeoff
and landing included), with the farthest excursion (``outside_area_max_m``). This is the
figure to report about the fence, not the controller's own count of setpoints it refused.

Separation truth: from the first episode's scheduling to the last one's end, after every physics
tick the world takes the smallest horizontal distance between two airborne vehicles
(``min_horizontal_m``, with when and which, ``min_horizontal_at``, and per protocol state,
``min_horizontal_by_state_m``): the figure for the team's
horizontal separation (take-off and landing are left out: the fake's homes may coincide).

The world never tells the controller the truth: it only writes it to the ``--truth`` file
and, with ``--save`` / ``--rerun-connect``, to the flight recording (``Recorder.log_truth_record``).
Imports: numpy, ``mav_sat.learning.scenario`` / ``mav_sat.learning.rewards``, ``mav_sat.sitl``; never the controller.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from mav_sat.learning.episodes import Episodes
from mav_sat.learning.rewards import detection_matrix, global_reward
from mav_sat.learning.scenario import Scenario, target_positions
from mav_sat.sitl.clock import SimClock
from mav_sat.sitl.config import SitlConfig
from mav_sat.sitl.link import Sender
from mav_sat.sitl.vehicle_source import VehicleSource

if TYPE_CHECKING:  # the recording is optional (rerun): whoever makes one imports it
    from mav_sat.viz.recorder import Recorder

log = logging.getLogger(__name__)

WAITING, SCHEDULED, RUNNING, DONE = "waiting", "scheduled", "running", "done"
#: The team command (MAV_CMD_USER_1) and its kinds (param2).
TEAM_COMMAND, TEAM_START, TEAM_END = 31010, 0, 1
#: The start slots of a team are this much farther apart than its horizontal separation (m).
SLOT_CLEARANCE_M = 0.5


class World:
    """Targets, scoring and episodes.

    Args:
        cfg: Configuration (readiness, autostart, flight altitude): a ``mav_sat.sitl.config.SitlConfig``
            or anything with its fields ``ready_tol_m``, ``flight_alt_m``, ``alt_layer_m``,
            ``start_when_ready``, ``autostart_delay_s``, ``persona``, ``seed``, ``episodes_file``.
        scenario: The scenario (N = cfg.vehicles, M = cfg.targets).
        episodes: Target starts and POIs of every episode.
        vehicles: The vehicles, in index order (``mav_sat.sitl.vehicle_source.VehicleSource``: the fake's
            in-process vehicles, or real autopilots read from their telemetry).
        announcers: One sender per vehicle for EP_START / EP_END (sysid i+1, WORLD_COMPID),
            routed to that vehicle's links and its companion's swarm link.
        clock: The simulated clock.
        truth: Open text file for JSON lines, or None.
        count_each_tick: Count outside-area samples every physics tick (the fake: its
            positions are the truth); False when the caller counts each reported position
            (:meth:`count_position`, real autopilots).
    """

    def __init__(self, cfg: SitlConfig, scenario: Scenario, episodes: Episodes,
                 vehicles: Sequence[VehicleSource], announcers: list[Sender], clock: SimClock,
                 truth: IO[str] | None, team: Sender | None = None, count_each_tick: bool = True) -> None:
        self.cfg = cfg
        self.scenario = scenario
        self.episodes = episodes
        self.vehicles = list(vehicles)
        self.count_each_tick = count_each_tick
        self.announcers = announcers
        self.team = team
        self.clock = clock
        self.truth = truth
        #: Optional flight recording (``mav_sat.viz.Recorder``): gets every truth record.
        self.recorder: Recorder | None = None
        #: More fields for the truth header (the world around real autopilots names its stack).
        self.header_extra: dict[str, Any] = {}
        self.state = WAITING
        self.episode = 0
        self.start_tick = 0
        self.step_k = 0
        self.cum_f = 0
        self.results: list[dict[str, Any]] = []
        self.next_announce_tick = 0
        self.done_tick: int | None = None
        self.ticks_per_s = clock.ticks_for(1.0)
        self.ticks_per_step = clock.ticks_for(scenario.dt_s)
        self.start_xy = np.asarray(scenario.agent_start_m, dtype=np.float64)
        #: Physics ticks each vehicle's true position was outside the area (whole run).
        self.outside_area_samples = [0] * len(self.vehicles)
        #: Farthest each vehicle went outside the area (m, horizontal distance to the box).
        self.outside_area_max_m = [0.0] * len(self.vehicles)
        self._outside_in_episode = [0] * len(self.vehicles)
        #: Smallest horizontal distance between two airborne vehicles during the episodes (m).
        self.min_horizontal_m = float("inf")
        self.min_horizontal_at: dict[str, Any] = {}
        #: ... and per protocol state (scheduled: the team at its start slots; running; waiting)
        self.min_horizontal_by_state_m: dict[str, float] = {}

    # -- targets ------------------------------------------------------------------------
    def episode_time_s(self) -> float:
        """Simulated time since the current episode started (0 before it)."""
        if self.state != RUNNING:
            return 0.0
        return max(0.0, (self.clock.tick - self.start_tick) * self.clock.dt_s)

    def target_xy(self) -> np.ndarray:
        """Current target positions, area frame (M, 2)."""
        e = min(self.episode, len(self.episodes) - 1)
        return target_positions(self.scenario, self.episodes.starts_m[e], self.episodes.pois_m[e],
                                self.episode_time_s())

    def vehicle_xy(self) -> np.ndarray:
        return np.array([[v.x, v.y] for v in self.vehicles], dtype=np.float64)

    # -- geofence truth ---------------------------------------------------------------
    def count_outside_area(self) -> None:
        """Count every vehicle whose true horizontal position is outside the area now."""
        for i, v in enumerate(self.vehicles):
            self.count_position(i, v.x, v.y)

    def count_position(self, i: int, x: float, y: float) -> None:
        """Count one sample of vehicle ``i`` at ``(x, y)`` (area frame) if it is outside the area."""
        ax, ay = self.scenario.area_x_m, self.scenario.area_y_m
        if 0.0 <= x <= ax and 0.0 <= y <= ay:
            return
        self.outside_area_samples[i] += 1
        self._outside_in_episode[i] += 1
        # distance from the box: per axis the overshoot beyond the nearer side
        dx, dy = max(-x, 0.0, x - ax), max(-y, 0.0, y - ay)
        self.outside_area_max_m[i] = max(self.outside_area_max_m[i], float(np.hypot(dx, dy)))

    def measure_separation(self) -> None:
        """Update ``min_horizontal_m`` with the airborne vehicles' true positions now."""
        up = [v for v in self.vehicles if v.known and v.airborne]
        for a in range(len(up)):
            for b in range(a + 1, len(up)):
                d = float(np.hypot(up[a].x - up[b].x, up[a].y - up[b].y))
                if d < self.min_horizontal_by_state_m.get(self.state, float("inf")):
                    self.min_horizontal_by_state_m[self.state] = round(d, 4)
                if d < self.min_horizontal_m:
                    self.min_horizontal_m = d
                    self.min_horizontal_at = {"sim_time_s": round(self.clock.now_s, 3), "episode": self.episode,
                                              "state": self.state, "vehicles": [up[a].index, up[b].index]}

    # -- readiness ----------------------------------------------------------------------
    def start_slot(self, index: int) -> tuple[float, float]:
        """Vehicle ``index``'s slot of the start cell (area frame, m; module docstring)."""
        n = len(self.vehicles)
        sep = float(getattr(self.cfg, "horizontal_separation_m", 0.0))
        if n <= 1 or sep <= 0.0:
            return float(self.start_xy[0]), float(self.start_xy[1])
        r = (sep + SLOT_CLEARANCE_M) / (2.0 * np.sin(np.pi / n))
        a = 2.0 * np.pi * index / n
        return float(self.start_xy[0] + r * np.cos(a)), float(self.start_xy[1] + r * np.sin(a))

    def vehicle_ready(self, v: VehicleSource) -> bool:
        tol = self.cfg.ready_tol_m
        alt = self.cfg.flight_alt_m + v.index * self.cfg.alt_layer_m  # each agent's own layer
        sx, sy = self.start_slot(v.index)  # and its own slot
        return (v.known and v.armed and v.airborne and v.offboard
                and float(np.hypot(v.x - sx, v.y - sy)) <= tol
                and abs(v.alt - alt) <= tol)

    def all_ready(self) -> bool:
        return all(self.vehicle_ready(v) for v in self.vehicles)

    # -- protocol -----------------------------------------------------------------------
    def step(self) -> None:
        """Advance the protocol by one physics tick (call after the vehicles moved)."""
        tick = self.clock.tick
        if self.count_each_tick:
            self.count_outside_area()
        if self.state in (SCHEDULED, RUNNING) or (self.state == WAITING and self.episode > 0):
            self.measure_separation()
        if self.state == WAITING:
            go = self.all_ready() if self.cfg.start_when_ready else (
                self.episode > 0 or self.clock.now_s >= self.cfg.autostart_delay_s)
            if go:
                self.start_tick = (tick // self.ticks_per_s + 2) * self.ticks_per_s
                self.state = SCHEDULED
                self.next_announce_tick = tick
                self.on_scheduled()
                log.info("episode %d scheduled to start at t=%.1f s", self.episode,
                         self.start_tick * self.clock.dt_s)
        if self.state == SCHEDULED and tick >= self.start_tick:
            self.state = RUNNING
            self.step_k = 0
            self.cum_f = 0
        if self.state == RUNNING:
            due = self.step_positions(tick)
            if due is not None:
                self._score_step(*due)
        if tick >= self.next_announce_tick:
            self._announce()
            self.next_announce_tick = tick + self.ticks_per_s

    def on_scheduled(self) -> None:
        """Called when an episode has just been scheduled (``start_tick`` set)."""

    def step_positions(self, tick: int) -> tuple[np.ndarray, list[float]] | None:
        """The vehicles' ``(xy (N, 2), altitudes)`` for step ``step_k + 1`` once it is due, else
        None. Here (the fake): at the world's tick of that step, the vehicles' positions now."""
        if tick < self.start_tick + (self.step_k + 1) * self.ticks_per_step:
            return None
        return self.vehicle_xy(), [v.alt for v in self.vehicles]

    def _score_step(self, vehicles: np.ndarray, alts: list[float]) -> None:
        sc = self.scenario
        self.step_k += 1
        k = self.step_k
        e = self.episode
        targets = target_positions(sc, self.episodes.starts_m[e], self.episodes.pois_m[e], k * sc.dt_s)
        det = detection_matrix(vehicles, targets, sc.detection_radius_m)
        f_k = int(global_reward(det))
        self.cum_f += f_k
        self._write({"type": "step", "episode": e, "step": k, "sim_time_s": round(self.clock.now_s, 6),
                     "detected": np.any(det, axis=0).tolist(), "F_k": f_k, "F": self.cum_f,
                     "vehicles_xy": vehicles.round(4).tolist(),
                     "vehicles_alt_m": [round(a, 4) for a in alts],
                     "targets_xy": targets.round(4).tolist()})
        if k == sc.horizon_steps:
            summary = {"type": "episode", "episode": e, "F": self.cum_f, "steps": k,
                       "start_sim_time_s": round(self.start_tick * self.clock.dt_s, 6),
                       "end_sim_time_s": round(self.clock.now_s, 6),
                       # ticks outside the area per vehicle, from scheduling to this episode's end
                       "outside_area_samples": list(self._outside_in_episode)}
            self._write(summary)
            self.results.append(summary)
            log.info("episode %d done: F = %d", e, self.cum_f)
            self._send_named("EP_END", e)
            self._send_team(TEAM_END, e)
            self.episode += 1
            if self.episode >= len(self.episodes):
                self.state = DONE
                self.done_tick = self.clock.tick
            else:
                self.state = WAITING
            self.next_announce_tick = self.clock.tick + self.ticks_per_s

    def _announce(self) -> None:
        if self.state in (SCHEDULED, RUNNING):
            self._send_named("EP_START", self.episode, self.start_tick * self.clock.dt_s)
            self._send_team(TEAM_START, self.episode, self.clock.unix_at(self.start_tick * self.clock.dt_s))
        elif self.state == WAITING and self.episode > 0:
            self._send_named("EP_END", self.episode - 1)
            self._send_team(TEAM_END, self.episode - 1)
        elif self.state == DONE:
            self._send_named("EP_END", -1)
            self._send_team(TEAM_END, -1)

    def _send_team(self, kind: int, episode: int, start_unix_s: float = 0.0) -> None:
        """The team command to every companion (see :meth:`team_command`)."""
        if self.team is not None:
            self.team_command(self.team, kind, episode, start_unix_s)

    def team_command(self, sender: Sender, kind: int, episode: int, start_unix_s: float) -> None:
        """The team command: COMMAND_INT to everyone (0/0), frame MISSION (2), command 31010,
        param1 episode, param2 kind, param3 decisions (the horizon), x/y UNIX s/us."""
        whole = int(start_unix_s)
        usec = min(999_999, int(round((start_unix_s - whole) * 1e6)))
        sender.mav.command_int_send(0, 0, 2, TEAM_COMMAND, 0, 0, float(episode), float(kind),
                                    float(self.scenario.horizon_steps), 0.0, whole, usec, 0.0)

    def _send_named(self, name: str, value: int, time_s: float | None = None) -> None:
        ms = int(round((self.clock.now_s if time_s is None else time_s) * 1000))
        for s in self.announcers:
            s.mav.named_value_int_send(ms, name.encode("ascii"), int(value))

    def _write(self, obj: dict[str, Any]) -> None:
        if self.truth is not None:
            self.truth.write(json.dumps(obj, separators=(",", ":")) + "\n")
            self.truth.flush()
        if self.recorder is not None:
            try:
                self.recorder.log_truth_record(obj)
            except Exception:  # noqa: BLE001 - a failing recording must not stop the world
                log.exception("flight recording failed; recording stopped, the simulation goes on")
                self.recorder = None

    def header(self) -> dict[str, Any]:
        return {"type": "header", "scenario": self.scenario.to_dict(), "n_episodes": len(self.episodes),
                "episodes": self.episodes.to_json_obj(), "autopilot": self.cfg.persona,
                "seed": None if self.cfg.episodes_file else self.cfg.seed,
                "episodes_file": self.cfg.episodes_file or None,
                "homes_xy": [list(v.home_xy) for v in self.vehicles], **self.header_extra}

    def write_header(self) -> None:
        self._write(self.header())

    def write_end(self, handler_exceptions: int) -> None:
        """The run's last truth record: the geofence truth and the handler exceptions."""
        self._write({"type": "end", "sim_time_s": round(self.clock.now_s, 6),
                     "episodes_done": len(self.results),
                     "outside_area_samples": list(self.outside_area_samples),
                     "outside_area_max_m": [round(d, 4) for d in self.outside_area_max_m],
                     "min_horizontal_m": self.min_horizontal_summary(),
                     "min_horizontal_by_state_m": dict(self.min_horizontal_by_state_m),
                     "handler_exceptions": handler_exceptions})

    def min_horizontal_summary(self) -> float | None:
        """``min_horizontal_m`` rounded, None when never measured (fewer than two airborne)."""
        return None if self.min_horizontal_m == float("inf") else round(self.min_horizontal_m, 4)
