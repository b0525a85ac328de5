"""The :class:`Recorder`: hooks called at the edges of the sitl's and the controllers' loops.

Every hook takes plain numbers and arrays (area frame, m; simulated seconds) and logs them
under the paths of :mod:`mav_sat.viz.paths`; none computes anything an algorithm needs, and
none is called from inside one. rerun's SDK queues what is logged and writes it from its own
thread, so a hook costs tens of microseconds per entity (``tests/test_viz.py`` bounds a whole
decision hook) and never waits for a viewer or the disk.

Build one with :func:`mav_sat.viz.start` (None when no recording is asked for).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

import mav_sat.viz.paths as paths
from mav_sat.viz.geometry import covariance_ellipse_xy, rectangle_xy

if TYPE_CHECKING:
    from mav_sat.learning.scenario import Scenario

log = logging.getLogger(__name__)

#: Agent colours (RGB), one per agent index (cycled).
AGENT_COLORS = ((31, 119, 180), (44, 160, 44), (148, 103, 189), (23, 190, 207),
                (140, 86, 75), (227, 119, 194), (188, 189, 34), (127, 127, 127))
TARGET_COLOR = (214, 39, 40)
TARGET_DETECTED_COLOR = (255, 200, 0)
AREA_COLOR = (200, 200, 200)
POI_COLOR = (255, 127, 14)
LABEL_COLORS = {"": (31, 119, 180), "sim": (44, 160, 44), "p1": (148, 103, 189)}
#: Most points kept in one trail (the sitl logs 1 point per step).
MAX_TRAIL_POINTS = 2000

Track = tuple[int, Sequence[float], Any]
"""``(track_id, mean_xy (area frame, m), cov_2x2 (m^2))`` as a controller believes it."""


def _agent(agent: int | str) -> str:
    return paths.agent_id(agent) if isinstance(agent, (int, np.integer)) else str(agent)


def _agent_index(agent: str) -> int:
    try:
        return int(agent.rsplit("_", 1)[-1])
    except ValueError:
        return 0


def _color(j: int, alpha: int | None = None) -> tuple[int, ...]:
    c = AGENT_COLORS[j % len(AGENT_COLORS)]
    return c if alpha is None else (*c, alpha)


class Recorder:
    """Hooks that log one process's view of a mission into a rerun recording.

    Args:
        stream: the ``rerun.RecordingStream`` (with its sinks set).
        label: default entity-path prefix of the hooks ("" for a flight).
        recording_id: the stream's recording id (shared by the processes of one flight).
        save_path: the ``.rrd`` this process writes, if any.
        send_blueprints: False (``--no-blueprint``): never send the layout, whatever a hook asks.
    """

    def __init__(self, stream: Any, label: str = "", recording_id: str | None = None,
                 save_path: Path | None = None, send_blueprints: bool = True) -> None:
        import rerun as rr

        self._rr = rr
        self.stream = stream
        self.label = label
        self.recording_id = recording_id
        self.save_path = save_path
        self.send_blueprints = send_blueprints
        self._trails: dict[str, list[tuple[float, float]]] = {}
        self._episode: dict[str, int | None] = {}
        self._tracks: dict[str, set[int]] = {}
        self._had_detections: dict[str, bool] = {}
        self._blueprint_labels: list[str] = []
        self._blueprint_args: dict[str, Any] | None = None
        self._truth_scenario: dict[str, Any] = {}
        self.closed = False

    # -- context manager --------------------------------------------------------------------
    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self, timeout_s: float = 10.0) -> None:
        """Flush what is queued (bounded wait) and close the sinks; the ``.rrd`` gets its footer."""
        if self.closed:
            return
        self.closed = True
        try:
            self.stream.flush(timeout_sec=timeout_s)
        except RuntimeError as exc:  # e.g. the viewer never came up: a recording never fails a flight
            log.warning("rerun recording %s: could not flush everything: %s", self.recording_id, exc)
        finally:
            self.stream.disconnect()

    def warm_up(self) -> None:
        """Run the controller's hooks once into a throwaway in-memory stream, before the flight.

        The first use of each rerun archetype costs ~140 ms of CPU (lazy imports, Arrow types;
        tools/bench_decision_hook.py measures it); in the flight's first decision that pause
        falls between two setpoints, and on a starved host it grew past PX4's 1 s offboard-loss
        time. Nothing reaches this recorder's sinks.
        """
        rr = self._rr
        stream = rr.RecordingStream(application_id="mav_sat_warm_up")
        stream.memory_recording()
        scratch = Recorder(stream, label=self.label, send_blueprints=False)
        try:
            scratch.log_event("episode", "warm-up", t_s=0.0, step=0, agent_id=0)
            scratch.log_decision(0, 0.0, 0, (0.0, 0.0), "stay", np.zeros(2), (0.0, 1.0, 10.0),
                                 tracks=[(1, (0.0, 0.0), np.eye(2))], events=[("geofence", "warm-up")],
                                 action_index=0, k=1)
            scratch.log_decision(0, 1.0, 1, (0.0, 0.0), "stay", np.zeros(2), (0.0, 1.0, 10.0), action_index=0, k=2)
            scratch.log_decision_timing(0, {"late_s": 0.0})
        finally:
            stream.disconnect()

    # -- helpers ----------------------------------------------------------------------------
    def _lab(self, label: str | None) -> str:
        return self.label if label is None else label

    def _time(self, t_s: float | None, step: int | None) -> None:
        if step is not None:
            self.stream.set_time(paths.TIMELINE_STEP, sequence=int(step))
        if t_s is not None and math.isfinite(t_s):
            self.stream.set_time(paths.TIMELINE_SIM_TIME, duration=float(t_s))

    def _log(self, path: str, *what: Any, static: bool = False) -> None:
        self.stream.log(path, *what, static=static)

    # -- the scene ----------------------------------------------------------------------------
    def log_scene(self, scenario: Scenario, *, label: str | None = None, blueprint: bool = True,
                  show_labels: Sequence[str] | None = None) -> None:
        """The static map: a y-up transform, the area rectangle, the POI box; F series styles;
        and (``blueprint``) the layout, re-sent with every label seen so far.

        Call once per label before its first step (the sitl for the flight; record_* for the
        simulator and P1). Controllers do not call it: the sitl's blueprint covers them.
        """
        rr, lab = self._rr, self._lab(label)
        ax, ay = float(scenario.area_x_m), float(scenario.area_y_m)
        m = paths.under(lab, "map")
        self._log(m, rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)  # north up on screen
        self._log(f"{m}/area", rr.LineStrips2D([rectangle_xy(0.0, 0.0, ax, ay)], colors=[AREA_COLOR],
                                               radii=[0.15], labels=[f"area {ax:g} m x {ay:g} m"],
                                               show_labels=False, draw_order=0.0), static=True)
        half = float(scenario.poi_box_m) / 2.0
        self._log(f"{m}/poi_box", rr.Boxes2D(centers=[[ax / 2.0, ay / 2.0]], half_sizes=[[half, half]],
                                             colors=[(*POI_COLOR, 255)], radii=[0.1], labels=["POI box"],
                                             show_labels=False, draw_order=1.0), static=True)
        color = LABEL_COLORS.get(lab, (90, 90, 90))
        title = paths.title_of(lab).split(" (")[0]
        self._log(paths.score(lab, "F_total"), rr.SeriesLines(colors=[color], names=[f"{title}: F cumulative"],
                                                              widths=[2.0]), static=True)
        self._log(paths.score(lab, "F_step"), rr.SeriesPoints(colors=[color], names=[f"{title}: F this step"],
                                                              marker_sizes=[2.5]), static=True)
        if lab not in self._blueprint_labels:
            self._blueprint_labels.append(lab)
        self._blueprint_args = {"n_agents": int(scenario.n_agents), "area_m": (ax, ay),
                                "action_names": tuple(scenario.action_names)}
        if blueprint:
            self.send_blueprint(show_labels)

    def send_blueprint(self, labels: Sequence[str] | None = None, q_label: str | None = None,
                       titles: dict[str, str] | None = None) -> None:
        """Send (again) the layout for ``labels`` (default: every label given to log_scene);
        ``titles``: a map title per label (e.g. with the episode's F)."""
        if self._blueprint_args is None:
            raise RuntimeError("send_blueprint needs log_scene first (it knows the scenario)")
        if not self.send_blueprints:
            return
        from mav_sat.viz.blueprint import build_blueprint

        labs = list(labels) if labels is not None else list(self._blueprint_labels)
        self.stream.send_blueprint(build_blueprint(labs, q_label=q_label, titles=titles, **self._blueprint_args))

    def start_episode(self, episode: int, *, t_s: float | None = None, step: int | None = None,
                      label: str | None = None, text: str | None = None) -> None:
        """Forget the trails and the tracks of the previous episode (also done by
        :meth:`log_world_step` when its ``episode`` changes)."""
        lab = self._lab(label)
        self._time(t_s, step)
        self._episode[lab] = int(episode)
        for key in [k for k in self._trails if k.startswith(paths.under(lab, "map") + "/")]:
            del self._trails[key]
        for key in [k for k in self._tracks if k.startswith(paths.under(lab, "map", "tracks") + "/")]:
            self._log(key, self._rr.Clear(recursive=True))
            del self._tracks[key]
        self._log(paths.under(lab, "events"), self._rr.TextLog(text or f"episode {episode} starts", level="INFO"))

    def _trail(self, path: str, xy: Any) -> list[tuple[float, float]]:
        trail = self._trails.setdefault(path, [])
        trail.append((float(xy[0]), float(xy[1])))
        if len(trail) > MAX_TRAIL_POINTS:
            del trail[: len(trail) - MAX_TRAIL_POINTS]
        return trail

    # -- ground truth (sitl, simulator) ---------------------------------------------------------
    def log_world_step(self, t_s: float, step: int, agents_m: Any, targets_m: Any, detections: Any,
                       f_step: float | None, f_total: float | None, *, episode: int | None = None,
                       detection_radius_m: float = 5.0, label: str | None = None) -> None:
        """Ground truth at one step: agents (with trails and detection circles of radius R0),
        targets (with trails; detected ones highlighted), detection segments, and F.

        Args:
            t_s: simulated time (s).
            step: ``step`` timeline value (:func:`mav_sat.viz.paths.global_step`).
            agents_m: ``(N, 2)`` true agent positions, area frame (m).
            targets_m: ``(M, 2)`` true target positions.
            detections: ``(N, M)`` bool, agent j within R0 of target i; or ``(M,)`` per target
                (then no segments are drawn).
            f_step: targets detected at this step (None at k = 0: not scored).
            f_total: F so far in this episode.
            episode: episode index; a new one restarts the trails.
        """
        rr, lab = self._rr, self._lab(label)
        if episode is not None and self._episode.get(lab) != int(episode):
            self.start_episode(int(episode), t_s=t_s, step=step, label=lab)
        self._time(t_s, step)
        agents = np.asarray(agents_m, dtype=np.float64).reshape(-1, 2)
        targets = np.asarray(targets_m, dtype=np.float64).reshape(-1, 2)
        det = np.asarray(detections, dtype=bool)
        per_target = np.atleast_1d(det if det.ndim == 1 else det.any(axis=0))
        m = paths.under(lab, "map")
        for j, xy in enumerate(agents):
            a = f"{m}/agents/{paths.agent_id(j)}"
            self._log(a, rr.Points2D([xy], radii=[0.8], colors=[_color(j)], labels=[paths.agent_id(j)],
                                     draw_order=30.0))
            self._log(f"{a}/trail", rr.LineStrips2D([self._trail(a, xy)], radii=[0.18], colors=[_color(j, 200)],
                                                    draw_order=20.0))
            self._log(f"{a}/detection_radius", rr.Ellipses2D(
                centers=[xy], half_sizes=[[detection_radius_m, detection_radius_m]], colors=[_color(j, 150)],
                line_radii=[0.08], draw_order=10.0))
        for i, xy in enumerate(targets):
            t = f"{m}/targets/{paths.target_id(i)}"
            hit = bool(per_target[i]) if i < per_target.size else False
            self._log(t, rr.Points2D([xy], radii=[1.1 if hit else 0.7],
                                     colors=[TARGET_DETECTED_COLOR if hit else TARGET_COLOR],
                                     labels=[f"{paths.target_id(i)}{' detected' if hit else ''}"], draw_order=40.0))
            self._log(f"{t}/trail", rr.LineStrips2D([self._trail(t, xy)], radii=[0.12],
                                                    colors=[(*TARGET_COLOR, 160)], draw_order=19.0))
        segs = []
        if det.ndim == 2:
            for j, i in zip(*np.nonzero(det), strict=True):
                if j < agents.shape[0] and i < targets.shape[0]:
                    segs.append([agents[j], targets[i]])
        if segs or self._had_detections.get(lab, False):
            self._log(f"{m}/detections", rr.LineStrips2D(segs, radii=[0.15], colors=[TARGET_DETECTED_COLOR],
                                                         draw_order=25.0))
        self._had_detections[lab] = bool(segs)
        if f_step is not None:
            self._log(paths.score(lab, "F_step"), rr.Scalars([float(f_step)]))
        if f_total is not None:
            self._log(paths.score(lab, "F_total"), rr.Scalars([float(f_total)]))

    def log_truth_record(self, obj: dict[str, Any], *, label: str | None = None, blueprint: bool = True) -> None:
        """One sitl ground-truth record (a ``--truth`` JSON line as a dict, ``docs/sitl.md``).

        The sitl's hook: pass every record the world writes. ``header`` -> :meth:`log_scene`;
        ``step`` -> :meth:`log_world_step` at its ``sim_time_s`` and
        ``step = global_step(episode, k, T)``, per-agent detections recomputed from
        ``vehicles_xy`` / ``targets_xy`` with :mod:`mav_sat.learning.rewards` (as the sitl scores them),
        ``F_k`` and ``F`` as written; ``episode`` -> an event line with the episode's F.
        """
        from mav_sat.learning.rewards import detection_matrix
        from mav_sat.learning.scenario import Scenario

        lab = self._lab(label)
        kind = obj.get("type")
        if kind == "header":
            sc = Scenario.from_dict(obj["scenario"])
            self._truth_scenario[lab] = sc
            self.log_scene(sc, label=lab, blueprint=blueprint)
        elif kind == "step":
            sc_step: Any = self._truth_scenario.get(lab)
            if sc_step is None:
                raise ValueError("a truth step record came before the header record")
            sc = sc_step
            e, k = int(obj["episode"]), int(obj["step"])
            agents = np.asarray(obj["vehicles_xy"], dtype=np.float64).reshape(-1, 2)
            targets = np.asarray(obj["targets_xy"], dtype=np.float64).reshape(-1, 2)
            det = detection_matrix(agents, targets, sc.detection_radius_m)
            self.log_world_step(float(obj["sim_time_s"]), paths.global_step(e, k, sc.horizon_steps), agents,
                                targets, det, obj["F_k"], obj["F"], episode=e,
                                detection_radius_m=sc.detection_radius_m, label=lab)
        elif kind == "episode":
            self.log_event("episode", f"episode {obj['episode']} done: F = {obj['F']}", level="INFO", label=lab)

    # -- beliefs (each controller) ----------------------------------------------------------------
    def log_decision(self, agent_id: int | str, t_s: float, step: int, own_cell: Sequence[float],
                     action_name: str, q_values: Any, setpoint_area: Sequence[float],
                     tracks: Iterable[Track] = (), events: Iterable[tuple[str, str] | str] = (), *,
                     action_index: int | None = None, k: int | None = None, label: str | None = None) -> None:
        """What one controller believed and chose at one decision.

        Args:
            agent_id: ``j`` or ``"uav_j"``.
            t_s, step: decision time (s, autopilot clock = sitl clock) and ``step`` timeline
                value (the step whose state the decision used: ``global_step(e, k - 1, T)``).
            own_cell: the agent's lattice cell (area frame, m).
            action_name: the chosen action (``scenario.action_names``).
            q_values: ``Q_j(s, .)`` in action order (logged as a bar chart), or None.
            setpoint_area: the fenced setpoint (area frame, m; x, y[, altitude]).
            tracks: ``(id, mean_xy, cov_2x2)`` of the tracks the controller holds; tracks
                logged before and absent now are cleared.
            events: ``(kind, text)`` (or text) events of this decision (geofence clamps ...).
            action_index: index of the action (logged as a scalar).
            k: the decision's step in its episode, for the text line.
        """
        rr, lab = self._rr, self._lab(label)
        agent = _agent(agent_id)
        j = _agent_index(agent)
        self._time(t_s, step)
        cell = np.asarray(own_cell, dtype=np.float64).reshape(-1)[:2]
        sp = np.asarray(setpoint_area, dtype=np.float64).reshape(-1)[:2]
        m = paths.under(lab, "map")
        if np.all(np.isfinite(cell)) and np.all(np.isfinite(sp)):
            self._log(f"{m}/setpoints/{agent}", rr.Arrows2D(origins=[cell], vectors=[sp - cell], radii=[0.22],
                                                            colors=[_color(j)], labels=[action_name],
                                                            show_labels=False, draw_order=35.0))
        q_text = ""
        if q_values is not None:
            q = np.asarray(q_values, dtype=np.float64).reshape(-1)
            self._log(paths.decision(lab, agent, "q"), rr.BarChart(np.nan_to_num(q, nan=0.0, posinf=0.0,
                                                                                  neginf=0.0), color=_color(j)))
            if action_index is not None and 0 <= action_index < q.size:
                q_text = f" Q={q[action_index]:.3f}"
        if action_index is not None:
            self._log(paths.decision(lab, agent, "action"), rr.Scalars([float(action_index)]))
        live = self._log_tracks(f"{m}/tracks/{agent}", agent, j, tracks)
        where = f"k={k} " if k is not None else ""
        self._log(paths.decision(lab, agent, "log"), rr.TextLog(
            f"{agent} {where}{action_name}{q_text} -> ({sp[0]:.1f}, {sp[1]:.1f}) tracks {len(live)}", level="DEBUG"))
        for ev in events:
            kind, text = ev if isinstance(ev, tuple) else ("event", str(ev))
            self.log_event(kind, text, agent_id=agent, label=lab)

    def _log_tracks(self, tpath: str, agent: str, j: int, tracks: Iterable[Track]) -> set[int]:
        """Each track as a dot and its covariance ellipse under ``tpath``; the tracks logged there
        before and absent now are cleared. Returns the ids logged."""
        rr = self._rr
        live: set[int] = set()
        for tid, mean, cov in tracks:
            tid = int(tid)
            live.add(tid)
            mean_a = np.asarray(mean, dtype=np.float64).reshape(2)
            p = f"{tpath}/{tid}"
            # Drawn above the true targets, so a track on its target shows as a dot in the agent's colour.
            self._log(p, rr.Points2D([mean_a], radii=[0.45], colors=[_color(j, 240)], labels=[f"{agent} #{tid}"],
                                     show_labels=False, draw_order=45.0))
            self._log(f"{p}/cov", rr.LineStrips2D([covariance_ellipse_xy(mean_a, cov)], radii=[0.1],
                                                  colors=[_color(j, 240)], draw_order=45.0))
        for tid in self._tracks.get(tpath, set()) - live:
            self._log(f"{tpath}/{tid}", rr.Clear(recursive=True))
        self._tracks[tpath] = live
        return live

    def log_decision_timing(self, agent_id: int | str, values: dict[str, float], *,
                            label: str | None = None) -> None:
        """How late one decision was (``values``: name -> number, e.g. ``late_s``, ``compute_ms``),
        one scalar series each under the agent's decisions, stamped with the time and step of
        the :meth:`log_decision` just before."""
        lab, agent = self._lab(label), _agent(agent_id)
        for name, v in values.items():
            self._log(paths.decision(lab, agent, f"timing/{name}"), self._rr.Scalars([float(v)]))

    def log_event(self, kind: str, text: str, *, t_s: float | None = None, step: int | None = None,
                  agent_id: int | str | None = None, level: str = "WARN", label: str | None = None) -> None:
        """A link, geofence or failsafe event as a text-log line (``[kind] text``).

        Without ``t_s``/``step`` it is stamped with the last time this recorder logged at.
        """
        lab = self._lab(label)
        self._time(t_s, step)
        path = paths.under(lab, "events") if agent_id is None else paths.under(lab, "events", _agent(agent_id))
        self._log(path, self._rr.TextLog(f"[{kind}] {text}", level=level))
