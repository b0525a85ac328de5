"""Autopilot logs into a mav_sat recording, beside the controller's own entities, and the layout.

:func:`merge_logs_into_recording` copies a recording's data (not its old layout), adds each vehicle's
log under the paths below and one blueprint, and writes the result atomically. Entity paths, next to
the flight's (:mod:`mav_sat.viz.paths`)::

    map/agents/uav_j                    the world's truth (existing: a filled dot)
    map/setpoints/uav_j                 the setpoint the controller sent (existing: an arrow)
    map/autopilot/uav_j/estimate        the autopilot's own estimate (a white square; + /trail)
    map/autopilot/uav_j/setpoint        the setpoint the autopilot received (an x)
    map/autopilot/uav_j/sim_truth       the simulator's state inside the autopilot (SITL; a small magenta ring)
    autopilot/uav_j/estimate_vs_truth_m   |estimate - world truth| per step (m)
    autopilot/uav_j/setpoint_error_m      |estimate - received setpoint| (m)
    autopilot/uav_j/alt_m, battery_v      the estimate's altitude (above the area origin), the battery
    autopilot/uav_j/events                modes, arming, failsafes (text log)

Everything on the map is logged per step (``step`` timeline, and ``sim_time`` = the vehicle's clock
mapped as :mod:`mav_sat.flightlog.align` says) so that it lines up with the world's truth and the
controller's decisions; the series are per step too, and events carry the step they fall in.

Imports: numpy, rerun (inside the functions), :mod:`mav_sat.flightlog`, :mod:`mav_sat.viz`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat.flightlog.align import Alignment, AreaTracks
from mav_sat.flightlog.model import FlightLog
from mav_sat.viz import paths
from mav_sat.viz.recorder import AGENT_COLORS

__all__ = ["autopilot_path", "build_log_blueprint", "log_vehicle", "merge_logs_into_recording"]

ESTIMATE_COLOR = (245, 245, 245)
SIM_TRUTH_COLOR = (255, 0, 255)


def autopilot_path(agent: str, *parts: str, on_map: bool = False) -> str:
    """``/map/autopilot/<agent>/...`` (``on_map``) or ``/autopilot/<agent>/...``."""
    return paths.join(*(("map",) if on_map else ()), "autopilot", agent, *parts)


def _step_of(al: Alignment, t_rec: float) -> int | None:
    if al.steps.size == 0:
        return None
    i = int(np.searchsorted(al.step_t_s, t_rec + 1e-9, side="right") - 1)
    return int(al.steps[max(i, 0)])


def log_vehicle(stream: Any, agent: str, log: FlightLog, tracks: AreaTracks, al: Alignment,
                truth_steps: np.ndarray, truth_xy: np.ndarray, decision_steps: np.ndarray) -> None:
    """Log one vehicle's autopilot log into ``stream`` (module docstring)."""
    import rerun as rr

    j = int(agent.rsplit("_", 1)[-1])
    col = AGENT_COLORS[j % len(AGENT_COLORS)]
    est, sp, sim = tracks.estimate, tracks.setpoints, tracks.truth
    m_est = autopilot_path(agent, "estimate", on_map=True)
    m_sp = autopilot_path(agent, "setpoint", on_map=True)
    m_sim = autopilot_path(agent, "sim_truth", on_map=True)
    _log_series_styles(stream, agent, col)
    truth = dict(zip(truth_steps.tolist(), [tuple(r) for r in truth_xy.tolist()], strict=True))
    trail: list[tuple[float, float]] = []
    prev_step: int | None = None
    decided = set(decision_steps.tolist())
    for s, t_rec in zip(al.steps.tolist(), al.step_t_s.tolist(), strict=True):
        t_log = t_rec - al.offset_s
        # an episode starts at a decision step whose step before has no decision (its last step)
        if prev_step is None or s != prev_step + 1 or (s in decided and (s - 1) not in decided):
            trail = []
        prev_step = s
        stream.set_time(paths.TIMELINE_STEP, sequence=int(s))
        stream.set_time(paths.TIMELINE_SIM_TIME, duration=float(t_rec))
        x, y, alt = est.at(t_log, "x_m"), est.at(t_log, "y_m"), est.at(t_log, "alt_m")
        if np.isfinite(x) and np.isfinite(y):
            trail.append((float(x), float(y)))
            stream.log(m_est, rr.Boxes2D(centers=[[x, y]], half_sizes=[[1.0, 1.0]], colors=[ESTIMATE_COLOR],
                                         radii=[0.14], labels=[f"{agent} autopilot"], show_labels=False,
                                         draw_order=38.0))
            stream.log(f"{m_est}/trail", rr.LineStrips2D([trail], radii=[0.05], colors=[(*ESTIMATE_COLOR, 110)],
                                                         draw_order=37.0))
            stream.log(autopilot_path(agent, "alt_m"), rr.Scalars([float(alt)]))
            if s in truth:
                tx, ty = truth[s]
                stream.log(autopilot_path(agent, "estimate_vs_truth_m"), rr.Scalars([float(np.hypot(x - tx, y - ty))]))
        if len(sp):
            i = int(np.searchsorted(sp.t_s, t_log, side="right") - 1)
            if i >= 0:
                px, py = float(sp["x_m"][i]), float(sp["y_m"][i])
                d = 0.5
                cross = [[[px - d, py - d], [px + d, py + d]], [[px - d, py + d], [px + d, py - d]]]
                stream.log(m_sp, rr.LineStrips2D(cross, radii=[0.1], colors=[col], draw_order=36.0))
                if np.isfinite(x):
                    stream.log(autopilot_path(agent, "setpoint_error_m"), rr.Scalars([float(np.hypot(x - px, y - py))]))
        if len(sim):
            sx, sy = sim.at(t_log, "x_m"), sim.at(t_log, "y_m")
            if np.isfinite(sx):
                stream.log(m_sim, rr.Ellipses2D(centers=[[sx, sy]], half_sizes=[[0.3, 0.3]], colors=[SIM_TRUTH_COLOR],
                                                line_radii=[0.06], draw_order=39.0))
        if len(log.battery):
            v = log.battery.at(t_log, "voltage_v")
            if np.isfinite(v):
                stream.log(autopilot_path(agent, "battery_v"), rr.Scalars([float(v)]))
    _log_events(stream, agent, log, al)


def _log_series_styles(stream: Any, agent: str, col: tuple[int, int, int]) -> None:
    """The colour and name of each of the vehicle's time series (static)."""
    import rerun as rr

    stream.log(autopilot_path(agent, "estimate_vs_truth_m"),
               rr.SeriesLines(colors=[col], names=[f"{agent}: autopilot estimate - world truth (m)"]), static=True)
    stream.log(autopilot_path(agent, "setpoint_error_m"),
               rr.SeriesLines(colors=[col], names=[f"{agent}: received setpoint - estimate (m)"]), static=True)
    stream.log(autopilot_path(agent, "alt_m"), rr.SeriesLines(colors=[col], names=[f"{agent}: altitude (m)"]),
               static=True)
    stream.log(autopilot_path(agent, "battery_v"), rr.SeriesLines(colors=[col], names=[f"{agent}: battery (V)"]),
               static=True)


def _log_events(stream: Any, agent: str, log: FlightLog, al: Alignment) -> None:
    """The autopilot's mode changes, armings and failsafes as text-log lines at their recording time."""
    import rerun as rr

    events = sorted([*log.modes, *log.arming, *log.failsafes], key=lambda e: e.t_s)
    for ev in events:
        t_rec = ev.t_s + al.offset_s
        s = _step_of(al, t_rec)
        stream.set_time(paths.TIMELINE_SIM_TIME, duration=float(t_rec))
        if s is not None:
            stream.set_time(paths.TIMELINE_STEP, sequence=s)
        level = "WARN" if ev.kind == "failsafe" else "INFO"
        stream.log(autopilot_path(agent, "events"),
                   rr.TextLog(f"[{agent} {log.autopilot}] {ev.kind}: {ev.text} at {ev.t_s:.1f} s (boot)", level=level))


def build_log_blueprint(agents: list[str], area_m: tuple[float, float], labels: list[str], focus: str,
                        zoom: dict[str, tuple[float, float, float, float]] | None = None) -> Any:
    """The layout: the flight's map (every vehicle: world truth, controller's setpoints, autopilots'
    estimates and received setpoints), a tab per vehicle with only its own (``zoom``: its bounds, x0, y0,
    x1, y1 in the area frame), the simulator and P1 maps if present; below, the estimate-vs-truth and
    setpoint-error series and the autopilots' events."""
    import rerun.blueprint as rrb

    ax, ay = area_m
    pad = 0.04 * max(ax, ay)
    bounds = rrb.VisualBounds2D(x_range=[-pad, ax + pad], y_range=[-(ay + pad), pad])
    flight = rrb.Spatial2DView(origin="/", contents="/map/**", visual_bounds=bounds,
                               name="flight: world truth (dot), controller's setpoint (arrow), "
                                    "autopilot's estimate (square), setpoint received (x)")
    tabs = []
    for a in agents:
        x0, y0, x1, y1 = (zoom or {}).get(a, (0.0, 0.0, ax, ay))
        own = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0])  # the map flips y
        tabs.append(rrb.Spatial2DView(
            origin="/", visual_bounds=own, name=f"{a}: truth, controller's belief, autopilot's estimate",
            contents=["/map", "/map/area", "/map/poi_box", "/map/targets/**", f"/map/agents/{a}/**",
                      f"/map/setpoints/{a}", f"/map/tracks/{a}/**", f"/map/autopilot/{a}/**"]))
    focus_i = agents.index(focus) if focus in agents else 0
    others = [rrb.Spatial2DView(origin=paths.origin_of(lab), contents=f"{paths.join(lab, 'map')}/**",
                                visual_bounds=bounds, name=paths.title_of(lab)) for lab in labels if lab]
    top = rrb.Horizontal(flight, rrb.Tabs(*tabs, active_tab=focus_i), *others)
    err = rrb.TimeSeriesView(origin="/", name="autopilot estimate - world truth (m)",
                             contents=[f"+ /autopilot/{a}/estimate_vs_truth_m" for a in agents],
                             plot_legend=rrb.PlotLegend(corner="LeftTop"))
    sperr = rrb.TimeSeriesView(origin="/", name="setpoint received - estimate (m)",
                               contents=[f"+ /autopilot/{a}/setpoint_error_m" for a in agents],
                               plot_legend=rrb.PlotLegend(corner="LeftTop"))
    log_view = rrb.TextLogView(origin="/", name="autopilots' events and the flight's",
                               contents=["+ /autopilot/**", "+ /events/**"],
                               columns=rrb.TextLogColumns(text_log_columns=[rrb.encodings.TextLogColumn("Body")]))
    return rrb.Blueprint(
        rrb.Vertical(top, rrb.Horizontal(err, sperr, log_view), row_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=paths.TIMELINE_STEP, play_state="paused"),
        collapse_panels=False)


def merge_logs_into_recording(src: Path, out: Path, logs: Mapping[str, FlightLog], tracks: Mapping[str, AreaTracks],
                              alignments: Mapping[str, Alignment], view: Any, focus: str | None = None,
                              at_step: int | None = None) -> Path:
    """Write ``out``: ``src``'s data (its blueprint, and any autopilot entities of these vehicles merged
    before, dropped), each vehicle's log, one new blueprint.

    The file is written to a temporary name beside ``out`` and renamed (``out`` may be ``src``)."""
    import rerun as rr
    import rerun.chunk as rc

    reader = rc.RrdReader(str(src))
    rec = reader.recordings()[0]
    # a log merged before (the same recording merged again) is replaced, not doubled
    old = tuple(p for a in logs for p in (autopilot_path(a, on_map=True), autopilot_path(a)))
    chunks = [c for c in reader.stream(store=rec).to_chunks()
              if not any(c.entity_path == p or c.entity_path.startswith(p + "/") for p in old)]
    labels = sorted({c.entity_path.split("/")[1] for c in chunks} & {"sim", "p1"})
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp.rrd")
    stream = rr.RecordingStream(rec.application_id, recording_id=rec.recording_id)
    try:
        stream.save(str(tmp))
        rr.send_chunks(chunks, recording=stream)
        for agent in sorted(logs):
            v = view.agent(agent)
            log_vehicle(stream, agent, logs[agent], tracks[agent], alignments[agent], v.truth_steps, v.truth_xy,
                        v.decision_steps)
        area = view.area_m or (50.0, 50.0)
        agents = sorted(view.agents)
        zoom = {}
        for a in agents:
            xy = view.agent(a).truth_xy
            if xy.shape[0]:
                lo, hi = xy.min(axis=0) - 4.0, xy.max(axis=0) + 4.0
                zoom[a] = (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))
        stream.send_blueprint(build_log_blueprint(agents, area, ["", *labels], focus or sorted(logs)[0], zoom))
        stream.flush()
        stream.disconnect()
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            tmp.unlink()
    return out
