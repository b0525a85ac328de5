"""P1 as an arc-flow mixed-integer program over the time-expanded lattice (highspy).

This is the model that is exact on its own, for any N, M, T and area. In the default route
(:func:`mav_sat.optimal.solve_episodes`) it only runs when the path model (:mod:`.colgen`)
leaves a gap, seeded with that model's incumbent and bound: its LP has ~230k columns on a
paper episode (about 3 s of CPU cold) against the path model's ~100 rows.

Model (one episode; all agents start together, so they are interchangeable and one integer
flow of value at most ``N`` describes the team):

* nodes ``(t, p)``: cell ``p`` at step ``t``. A *zone node* is a reachable cell within R0
  of some target at ``t``; a *transit node* is one an agent may need to pass through;
* entry ``e_v >= 0`` for every zone node ``v``: agents whose first zone visit is ``v``
  (they flew there from the start by some legal path, which exists since ``v`` is reachable);
* arc flow ``a_uv >= 0`` for every legal move between kept nodes of consecutive steps;
* zone occupancy ``y_v in {0..N}`` (integer): ``y_v = e_v + sum_u a_uv``;
* coverage ``c_ti in {0, 1}`` for every target ``i`` and step ``t`` at which any agent could
  cover it, ``c_ti <= sum of y_v over zone nodes v within R0 of target i at t``;

    maximise ``sum c_ti``  s.t.  ``sum e_v <= N``;
    ``sum_w a_vw <= y_v`` (zone node) or ``<= sum_u a_uv`` (transit node).

Outflow may be less than inflow: an agent that can no longer reach any zone stays put, so its
flow may stop. Only ``y`` and ``c`` are integer: given integer zone occupancies the rest is a
network flow with integer bounds, which has an integral solution, so arc flows can be
continuous; trajectories are read from an integral flow of the final (LP) re-solve.

Pruning, all exact:

* a node must be reachable from the start by step ``t`` (every kept node is);
* before its first zone visit an agent is represented by the entry arc, so transit nodes are
  only cells reachable from an earlier zone node;
* after its last zone visit an agent's position does not matter, so a transit node must
  also reach some later zone node;
* coverage variables exist only where the R0-disc meets the reachable set.

Integrality of the objective lets the search stop at an absolute gap below 1.
highspy is imported inside :func:`solve_milp`: it is the optional "optimal" extra.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import numpy as np

from mav_sat.optimal.lattice import Lattice, backtrack_to, dilate_max

#: Largest arc-flow model built (columns); HiGHS needs about 1 GB per million of them.
MAX_COLUMNS = 2_000_000


class ModelTooLarge(ValueError):
    """The arc-flow model of an episode exceeds :data:`MAX_COLUMNS`."""


@dataclass(frozen=True)
class MilpSolution:
    """One episode's MILP outcome.

    Attributes:
        objective: Objective value of the best solution found (detections).
        bound: Proven upper bound on F (HiGHS' dual bound, or the objective when optimal).
        status: ``"optimal"``, ``"time_limit"``, or HiGHS' model status text otherwise.
        cells: ``(N, T + 1, 2)`` lattice cells of the agents, or None without a solution.
        solve_wall_s: Wall time of the call, building the model included (s).
        n_cols: Number of columns of the model (before HiGHS' presolve).
        n_int: Number of integer columns.
    """

    objective: float
    bound: float
    status: str
    cells: np.ndarray | None
    solve_wall_s: float
    n_cols: int
    n_int: int


@dataclass
class _Network:
    """Time-expanded lattice of one episode, after pruning."""

    t1: int
    node_t: np.ndarray      # (V,) step of each node
    node_cell: np.ndarray   # (V, 2) cell of each node
    zone_of_node: np.ndarray  # (V,) index among zone nodes, -1 for transit nodes
    arc_tail: np.ndarray    # (A,) node ids
    arc_head: np.ndarray    # (A,)
    zone_nodes: np.ndarray  # (Z,) node id of each zone node
    cov_rows: list[tuple[int, int, np.ndarray]]  # (t, i, zone indices covering target i at t)


def build_network(lattice: Lattice, reach: np.ndarray, cover: np.ndarray) -> _Network:
    """Nodes, arcs and coverage sets for one episode (see the module docstring).

    Args:
        reach: ``(T + 1, nx, ny)`` reachable cells per step.
        cover: ``(T + 1, M, nx, ny)`` coverage masks of the episode.
    """
    t1, m = cover.shape[:2]
    cover = np.asarray(cover & reach[:, None])
    cover[0] = False
    zone: np.ndarray = np.asarray(cover.any(axis=1))
    fwd = np.zeros_like(zone)  # reachable from an earlier zone node
    for t in range(1, t1):
        fwd[t] = dilate_max(fwd[t - 1] | zone[t - 1], lattice.moves) & reach[t]
    bwd = np.zeros_like(zone)  # can reach a later zone node
    for t in range(t1 - 2, -1, -1):
        bwd[t] = dilate_max(bwd[t + 1] | zone[t + 1], lattice.moves, reverse=True)
    keep = zone | (fwd & bwd)
    node_id = np.full(keep.shape, -1, dtype=np.int64)
    node_id[keep] = np.arange(int(keep.sum()))
    node_t, nx_, ny_ = np.nonzero(keep)
    zone_of_node = np.full(len(node_t), -1, dtype=np.int64)
    zone_nodes = node_id[zone]
    zone_of_node[zone_nodes] = np.arange(len(zone_nodes))

    tails, heads = [], []
    nx, ny = lattice.shape
    for t in range(2, t1):
        for dx, dy in lattice.moves:
            dx, dy = int(dx), int(dy)
            xs = slice(max(0, -dx), nx - max(0, dx))
            ys = slice(max(0, -dy), ny - max(0, dy))
            xd = slice(max(0, dx), nx - max(0, -dx))
            yd = slice(max(0, dy), ny - max(0, -dy))
            src, dst = node_id[t - 1, xs, ys], node_id[t, xd, yd]
            ok = (src >= 0) & (dst >= 0)
            tails.append(src[ok])
            heads.append(dst[ok])
    cov_rows = []
    for t in range(1, t1):
        for i in range(m):
            if cover[t, i].any():
                cov_rows.append((t, i, zone_of_node[node_id[t][cover[t, i]]]))
    return _Network(
        t1=t1, node_t=node_t, node_cell=np.stack([nx_, ny_], axis=1), zone_of_node=zone_of_node,
        arc_tail=np.concatenate(tails) if tails else np.zeros(0, np.int64),
        arc_head=np.concatenate(heads) if heads else np.zeros(0, np.int64),
        zone_nodes=zone_nodes, cov_rows=cov_rows,
    )


def solve_milp(
    lattice: Lattice, reach: np.ndarray, cover: np.ndarray, n_agents: int,
    time_limit_s: float | None = None, start_cells: np.ndarray | None = None,
    threads: int | None = None, upper_bound: float | None = None,
) -> MilpSolution:
    """Solve P1 exactly for one episode with HiGHS.

    Args:
        reach: ``(T + 1, nx, ny)`` reachable cells (:func:`~mav_sat.optimal.lattice.reach_masks`).
        cover: ``(T + 1, M, nx, ny)`` coverage masks of the episode.
        time_limit_s: Wall-clock limit for HiGHS; on expiry the best solution found is
            returned with status ``"time_limit"`` and the proven bound.
        start_cells: Optional ``(K, T + 1, 2)`` legal agent paths (K <= N) handed to HiGHS as
            a first incumbent (e.g. the per-target DP paths).
        threads: HiGHS thread count (None: HiGHS' default).
        upper_bound: A known bound on P1 (e.g. from :mod:`.colgen`), added as the row
            ``sum c <= upper_bound`` so the search stops when an incumbent reaches it.

    Raises:
        ImportError: with an install hint, if highspy is missing.
    """
    highspy = require_highspy()
    import scipy.sparse as sp

    build_wall_s = time.perf_counter()
    net = build_network(lattice, reach, cover)
    t1 = net.t1
    n_arc, n_zone, n_cov = len(net.arc_tail), len(net.zone_nodes), len(net.cov_rows)
    if n_cov == 0:  # no target is ever coverable: every trajectory scores 0
        stay = np.broadcast_to(np.array(lattice.start), (n_agents, t1, 2)).copy()
        return MilpSolution(0.0, 0.0, "optimal", stay, 0.0, 0, 0)
    n_node = len(net.node_t)
    c_arc, c_ent, c_y, c_cov = 0, n_arc, n_arc + n_zone, n_arc + 2 * n_zone
    n_col = c_cov + n_cov
    if n_col > MAX_COLUMNS:
        raise ModelTooLarge(
            f"the arc-flow MILP would have {n_col} columns (limit {MAX_COLUMNS}; about 1 GB of "
            f"solver memory per million); use a coarser lattice, a shorter horizon or the path model")
    # rows: [0, n_node) outflow <= inflow; [n_node, +n_zone) occupancy definition;
    #       then the entry total; then one coverage row per (t, i)
    r_def, r_ent, r_cov = n_node, n_node + n_zone, n_node + n_zone + 1
    n_row = r_cov + n_cov + (upper_bound is not None)
    arcs = np.arange(n_arc)
    zones = np.arange(n_zone)
    is_transit_head = net.zone_of_node[net.arc_head] < 0
    rows = [net.arc_tail, net.arc_head[is_transit_head], r_def + net.zone_of_node[net.arc_head[~is_transit_head]],
            net.zone_nodes, r_def + zones,   # y_v: -1 in its outflow row, +1 in its definition
            r_def + zones, np.full(n_zone, r_ent)]  # e_v: -1 in the definition, +1 in the total
    cols = [c_arc + arcs, c_arc + arcs[is_transit_head], c_arc + arcs[~is_transit_head],
            c_y + zones, c_y + zones, c_ent + zones, c_ent + zones]
    vals = [np.ones(n_arc), -np.ones(int(is_transit_head.sum())), -np.ones(int((~is_transit_head).sum())),
            -np.ones(n_zone), np.ones(n_zone), -np.ones(n_zone), np.ones(n_zone)]
    for k, (_t, _i, zidx) in enumerate(net.cov_rows):
        rows += [np.array([r_cov + k]), np.full(len(zidx), r_cov + k)]
        cols += [np.array([c_cov + k]), c_y + zidx]
        vals += [np.ones(1), -np.ones(len(zidx))]
    if upper_bound is not None:
        rows.append(np.full(n_cov, n_row - 1))
        cols.append(c_cov + np.arange(n_cov))
        vals.append(np.ones(n_cov))
    a = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n_row, n_col))
    inf = highspy.kHighsInf
    lp = highspy.HighsLp()
    lp.num_col_, lp.num_row_ = n_col, n_row
    lp.sense_ = highspy.ObjSense.kMaximize
    cost = np.zeros(n_col)
    cost[c_cov:] = 1.0
    lp.col_cost_ = cost
    lp.col_lower_ = np.zeros(n_col)
    upper = np.full(n_col, float(n_agents))
    upper[c_cov:] = 1.0
    lp.col_upper_ = upper
    row_lo = np.full(n_row, -inf)
    row_up = np.zeros(n_row)
    row_lo[r_def:r_ent] = 0.0
    row_up[r_ent] = float(n_agents)
    if upper_bound is not None:
        row_up[-1] = float(upper_bound)
    lp.row_lower_, lp.row_upper_ = row_lo, row_up
    lp.a_matrix_.format_ = highspy.MatrixFormat.kColwise
    lp.a_matrix_.num_col_, lp.a_matrix_.num_row_ = n_col, n_row
    lp.a_matrix_.start_ = a.indptr
    lp.a_matrix_.index_ = a.indices
    lp.a_matrix_.value_ = a.data
    integ = [highspy.HighsVarType.kContinuous] * c_y + [highspy.HighsVarType.kInteger] * (n_col - c_y)
    lp.integrality_ = integ

    h = _new_highs(highspy)
    h.silent()
    # The pruned model has little left for presolve to find; on paper episodes presolve cost
    # more time (about 1.5 s) than it saved.
    h.setOptionValue("presolve", "off")
    h.setOptionValue("mip_rel_gap", 0.0)
    h.setOptionValue("mip_abs_gap", 1.0 - 1e-6)  # F is an integer: a gap below 1 proves optimality
    if time_limit_s is not None:  # the limit covers building the model too
        h.setOptionValue("time_limit", max(0.01, float(time_limit_s) - (time.perf_counter() - build_wall_s)))
    if threads is not None:
        h.setOptionValue("threads", int(threads))
    h.passModel(lp)
    if start_cells is not None and len(start_cells):
        sol = _solution_from_paths(net, lattice, cover, start_cells, n_col, c_ent, c_y, c_cov)
        hs = highspy.HighsSolution()
        hs.col_value = sol
        hs.value_valid = True
        h.setSolution(hs)
    h.run()
    status_enum = h.getModelStatus()
    info = h.getInfo()
    if status_enum == highspy.HighsModelStatus.kOptimal:
        status = "optimal"
    elif status_enum == highspy.HighsModelStatus.kTimeLimit:
        status = "time_limit"
    else:
        status = h.modelStatusToString(status_enum)
    has_sol = info.primal_solution_status == highspy.SolutionStatus.kSolutionStatusFeasible
    cells = None
    objective = float("nan")
    if has_sol:
        x = np.asarray(h.getSolution().col_value)
        objective = float(np.round(x[c_cov:]).sum())
        y_int = np.round(x[c_y:c_cov])
        arc_x = x[c_arc:c_ent]
        ent_x = x[c_ent:c_y]
        if not (_is_integral(arc_x) and _is_integral(ent_x)):
            arc_x, ent_x = _integral_flow(h, highspy, y_int, c_ent, c_y, c_cov, n_col)
        cells = _decompose(net, lattice, reach, np.round(arc_x).astype(np.int64),
                           np.round(ent_x).astype(np.int64), n_agents)
    bound = objective if status == "optimal" else float(info.mip_dual_bound)
    return MilpSolution(objective=objective, bound=bound, status=status, cells=cells,
                        solve_wall_s=time.perf_counter() - build_wall_s, n_cols=n_col, n_int=n_col - c_y)


def require_highspy():
    """The highspy module, or ImportError saying how to install it (the "optimal" extra)."""
    try:
        import highspy
    except ImportError as exc:
        raise ImportError("the MILP needs highspy: pip install 'mav_sat[optimal]'") from exc
    return highspy


def _new_highs(highspy):
    """A silent ``Highs``. HiGHS prints a banner on file descriptor 1 when an instance is
    made; it goes to stderr here so that stdout stays clean (``mav-sat optimal --json``)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        return highspy.Highs()
    finally:
        os.dup2(saved, 1)
        os.close(saved)


def _is_integral(x: np.ndarray) -> bool:
    return bool(np.all(np.abs(x - np.round(x)) <= 1e-6))


def _integral_flow(h, highspy, y_int, c_ent, c_y, c_cov, n_col):
    """Re-solve the flow as an LP with the zone occupancies fixed; a simplex vertex of this
    network-matrix LP with integer bounds is integral."""
    idx = np.arange(c_y, c_cov, dtype=np.int32)
    h.changeColsBounds(len(idx), idx, y_int, y_int)
    h.changeColsIntegrality(n_col, np.arange(n_col, dtype=np.int32),
                            np.array([highspy.HighsVarType.kContinuous] * n_col))
    h.setOptionValue("solver", "simplex")
    h.run()
    x = np.asarray(h.getSolution().col_value)
    return x[:c_ent], x[c_ent:c_y]


def _decompose(net: _Network, lattice: Lattice, reach: np.ndarray, arc_x: np.ndarray,
               ent_x: np.ndarray, n_agents: int) -> np.ndarray:
    """Split an integral flow into ``n_agents`` paths of cells ``(N, T + 1, 2)``."""
    t1 = net.t1
    out_arcs: dict[int, list[int]] = {}
    for k in np.nonzero(arc_x > 0)[0]:
        out_arcs.setdefault(int(net.arc_tail[k]), []).append(int(k))
    remaining = arc_x.copy()
    cells = np.empty((n_agents, t1, 2), dtype=np.int64)
    cells[:] = lattice.start
    agent = 0
    for z in np.nonzero(ent_x > 0)[0]:
        for _ in range(int(ent_x[z])):
            if agent >= n_agents:
                break
            v = int(net.zone_nodes[z])
            t = int(net.node_t[v])
            cells[agent, : t + 1] = backtrack_to(lattice, reach, t, tuple(net.node_cell[v]))
            while True:
                nxt = next((k for k in out_arcs.get(v, ()) if remaining[k] > 0), None)
                if nxt is None:
                    break
                remaining[nxt] -= 1
                v = int(net.arc_head[nxt])
                cells[agent, int(net.node_t[v])] = net.node_cell[v]
            cells[agent, int(net.node_t[v]) + 1:] = net.node_cell[v]  # stay once it stops
            agent += 1
    return cells


def _solution_from_paths(net: _Network, lattice: Lattice, cover: np.ndarray, paths: np.ndarray,
                         n_col: int, c_ent: int, c_y: int, c_cov: int) -> np.ndarray:
    """Column values of the model for legal agent paths (an incumbent for HiGHS)."""
    nx, ny = lattice.shape
    key = net.node_t * (nx * ny) + net.node_cell[:, 0] * ny + net.node_cell[:, 1]
    order = np.argsort(key)
    arc_key = net.arc_tail * (len(net.node_t)) + net.arc_head
    arc_order = np.argsort(arc_key)
    x = np.zeros(n_col)
    for path in paths:
        t_idx = np.arange(net.t1)
        pk = t_idx * (nx * ny) + path[:, 0] * ny + path[:, 1]
        pos = np.searchsorted(key[order], pk)
        pos = np.minimum(pos, len(order) - 1)
        found = key[order][pos] == pk
        ids = np.where(found, order[pos], -1)
        zone_steps = [t for t in range(1, net.t1) if ids[t] >= 0 and net.zone_of_node[ids[t]] >= 0]
        if not zone_steps:
            continue
        first, last = zone_steps[0], zone_steps[-1]
        x[c_ent + net.zone_of_node[ids[first]]] += 1
        for t in range(first, last + 1):
            z = net.zone_of_node[ids[t]]
            if z >= 0:
                x[c_y + z] += 1
            if t < last:
                ak = ids[t] * len(net.node_t) + ids[t + 1]
                j = np.searchsorted(arc_key[arc_order], ak)
                x[arc_order[j]] += 1
    occ = x[c_y:c_cov]
    for k, (_t, _i, zidx) in enumerate(net.cov_rows):
        x[c_cov + k] = 1.0 if occ[zidx].sum() >= 1 else 0.0
    return x
