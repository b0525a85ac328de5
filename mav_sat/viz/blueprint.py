"""The viewer layout sent inside every recording: top-down maps, F over time, Q-values, events.

One map per label (the flight at ``/map``, a simulator run at ``/sim/map``, P1 at ``/p1/map``)
side by side, so a flight can be held against the simulator and P1 on the same episode; below
them F (cumulative and per step) of every label in one plot, each agent's Q-values at the time
cursor as bar charts, and the text log of decisions and events.

Imports rerun's blueprint module only inside :func:`build_blueprint`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import mav_sat.viz.paths as paths


def build_blueprint(labels: Sequence[str], n_agents: int, area_m: tuple[float, float],
                    action_names: Sequence[str], q_label: str | None = None,
                    timeline: str = paths.TIMELINE_SIM_TIME, titles: Mapping[str, str] | None = None) -> Any:
    """The :class:`rerun.blueprint.Blueprint` for ``labels`` (``""`` is the flight).

    Args:
        labels: which maps to show, in order.
        n_agents: agents whose Q-values get a bar chart.
        area_m: ``(area_x_m, area_y_m)``, for the maps' visual bounds.
        action_names: the bars' order, written in each Q-value view's title.
        q_label: the label whose Q-values are shown (default: the first label).
        timeline: the timeline the time panel starts on.
        titles: a map view's title per label (default :func:`mav_sat.viz.paths.title_of`).
    """
    import rerun.blueprint as rrb

    ax, ay = area_m
    pad = 0.04 * max(ax, ay)
    maps = []
    for lab in labels:
        origin = paths.origin_of(lab)
        # The map entity flips y (rerun's 2-D views draw y down), so bounds are in flipped space.
        name = (titles or {}).get(lab, paths.title_of(lab))
        maps.append(rrb.Spatial2DView(
            origin=origin, contents=f"{paths.join(origin, 'map')}/**", name=name,
            visual_bounds=rrb.VisualBounds2D(x_range=[-pad, ax + pad], y_range=[-(ay + pad), pad])))
    score_contents = []
    for lab in labels:
        score_contents += [f"+ {paths.score(lab, 'F_total')}", f"+ {paths.score(lab, 'F_step')}"]
    f_view = rrb.TimeSeriesView(origin="/", contents=score_contents, name="F: cumulative and per step",
                                plot_legend=rrb.PlotLegend(corner="LeftTop"))
    ql = labels[0] if q_label is None and labels else (q_label or "")
    qtitle = " ".join(action_names)
    q_views = [rrb.BarChartView(origin=paths.decision(ql, paths.agent_id(j), "q"),
                                name=f"Q {paths.agent_id(j)}: {qtitle}",
                                plot_legend=rrb.PlotLegend(visible=False)) for j in range(n_agents)]
    # Every label's events, but the decisions of the Q-value label only (one line per agent and step).
    log_contents = [f"+ {paths.under(lab, 'events')}/**" for lab in labels]
    log_contents.append(f"+ {paths.under(ql, 'decisions')}/**")
    log_view = rrb.TextLogView(
        origin="/", contents=log_contents, name="decisions and events",
        columns=rrb.TextLogColumns(text_log_columns=[rrb.encodings.TextLogColumn("Body")]))
    bottom = rrb.Horizontal(f_view, rrb.Grid(*q_views, grid_columns=2 if n_agents > 1 else 1), log_view,
                            column_shares=[2.4, 4.8, 2.0])
    return rrb.Blueprint(
        rrb.Vertical(rrb.Horizontal(*maps), bottom, row_shares=[3, 2]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline=timeline, play_state="following"),
        collapse_panels=False,
    )
