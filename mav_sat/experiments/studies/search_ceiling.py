"""How much F a search can give at N = 4, M = 4: a ceiling for any policy with the paper's sensing.

With one pursuer per target (target ``i`` enters from side ``i``, the reference team's roles,
``mav_sat.learning.heuristic``), the search for a target is an *open-loop* path: until its
target is first detected, what a pursuer sees of it is "not here", which is the same on every
episode, so the best search is one fixed sequence of moves from the start, whatever the policy
and however much memory it keeps. If the target is then tracked on every later step, the
target's share of F is ``T + 1 - s`` for a first detection at step ``s`` (0 if never), and the
path's value is that share averaged over the target model. This module scores paths that way and
looks for better ones than the reference team's:

* :func:`base_rule_path`: the path the reference team's search rule flies for target ``i`` while
  it is never detected (its belief shrinking under that pursuer's own sweep);
* :func:`local_search`: best-improvement hill climbing over single-move changes, swaps of
  neighbouring moves, and a move inserted or removed (the rest shifted);
* :func:`anneal`: simulated annealing over rewrites of up to 5 consecutive moves;
* :func:`reflect`: a path for one side's target mapped to another side's by the square's
  symmetry (the start, the POI box and the target model are symmetric), so each side's search
  can start from the best of all four.

Every search scores on training trajectories and is then scored on other episodes, so a path
cannot fit its own sample. The sum over targets is optimistic for the team (tracking is perfect,
nothing is seen of another pursuer's target) and is a figure of the best path *found*, not a
proof that none is better. numpy (plus the reference team's compiled search value); never imports
MAVLink code.

``python tools/search_ceiling.py`` (:func:`main`):
The search ceiling at N = 4, M = 4: how much of P1 one pursuer per target can reach.

For each target of the scaling study's N = 4, M = 4 configuration (targets from all sides), the
open-loop search path of the reference team's rule, the best of the four sides' rule paths mapped
to it by the square's symmetry and climbed, and the best path simulated annealing then finds
(mav_sat.experiments.studies.search_ceiling), each scored as if the target were tracked on every step
after its first detection. Paths are searched on
``--train-episodes`` trajectories (seed ``--train-seed``) and scored on the scaling study's 500
evaluation episodes (seed 12345), where P1 is solved here too, and on ``--holdout`` further
trajectories (seed ``--holdout-seed``), whose mean has a smaller sampling error than the 500's.
The sum over targets, against P1 and against 85 % of P1, says whether the target is within
reach of any team with the paper's sensing that gives each target one pursuer.

    .venv/bin/python tools/search_ceiling.py [--train-episodes 3000] [--anneal 400]

Writes results/search_ceiling.json and .md (mav_sat.experiments.harness.provenance).
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.studies.scaling import CONFIGS, EVAL_SEED
from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.scenario import SIDES, Scenario


def path_values(scenario: Scenario, paths: np.ndarray, traj: np.ndarray, target: int) -> np.ndarray:
    """Value of each open-loop path, ``(B,)``: the mean over trajectories of ``T + 1 - s``,
    ``s`` the first step ``1..T`` at which the path is within ``R0`` of target ``target`` (0 if
    never).

    Args:
        paths: ``(B, T)`` action indices into ``scenario.action_deltas_m``; a move that would leave
            the area is not flown (the pursuer stays), as in the team's own legal-action rule.
        traj: ``(E, T + 1, M, 2)`` target trajectories (area frame, m).
    """
    paths = np.atleast_2d(np.asarray(paths, dtype=np.int64))
    horizon = scenario.horizon_steps
    if paths.shape[1] != horizon or traj.shape[1] != horizon + 1:
        raise ValueError(f"paths need {horizon} moves and trajectories {horizon + 1} steps, got "
                         f"{paths.shape[1]} and {traj.shape[1]}")
    deltas = scenario.action_deltas_m
    hi = np.array([scenario.area_x_m, scenario.area_y_m])
    r2 = scenario.detection_radius_m ** 2
    pos = np.tile(np.asarray(scenario.agent_start_m, dtype=np.float64), (len(paths), 1))
    unseen = np.ones((len(paths), traj.shape[0]), dtype=bool)
    total = np.zeros(len(paths))
    for t in range(1, horizon + 1):
        nxt = pos + deltas[paths[:, t - 1]]
        legal = np.all((nxt >= 0.0) & (nxt <= hi), axis=1)
        pos = np.where(legal[:, None], nxt, pos)
        hit = unseen & (((traj[None, :, t, target] - pos[:, None]) ** 2).sum(-1) <= r2)
        total += hit.sum(axis=1) * (horizon + 1 - t)
        unseen &= ~hit
    return total / traj.shape[0]


def base_rule_path(scenario: Scenario, target: int, particles: np.ndarray, discount: float) -> np.ndarray:
    """The reference team's search rule for ``target``, flown from the start by one pursuer that
    never detects it, ``(T,)`` actions: at each step the legal move of largest search value over
    the particles ``(K, T + 1, M, 2)`` not yet swept (``heuristic._search_value``)."""
    from mav_sat.learning.heuristic import _search_value

    deltas = scenario.action_deltas_m
    r0 = float(scenario.detection_radius_m)
    vmax = float(np.abs(deltas).sum(axis=1).max())
    alive = np.ones((scenario.n_targets, particles.shape[0]), dtype=np.bool_)
    x, y = (float(v) for v in scenario.agent_start_m)
    path = np.zeros(scenario.horizon_steps, dtype=np.int64)
    for t in range(scenario.horizon_steps):
        if t > 0:
            d2 = ((particles[:, t, target] - (x, y)) ** 2).sum(-1)
            alive[target] &= d2 > r0 * r0
        best_v = -math.inf
        for a in range(len(deltas)):
            nx, ny = x + deltas[a, 0], y + deltas[a, 1]
            if not (0.0 <= nx <= scenario.area_x_m and 0.0 <= ny <= scenario.area_y_m):
                continue
            v = _search_value(nx, ny, t + 1, particles, alive, target, r0, vmax, discount)
            if v > best_v:
                best_v, path[t] = v, a
        x, y = x + deltas[path[t], 0], y + deltas[path[t], 1]
    return path


#: The reflection of the square that takes the west side to each side, on displacements (dx, dy):
#: west, east, south, north (``mav_sat.learning.scenario.SIDES``; target ``i`` enters from side
#: ``i mod 4`` when targets come from all sides).
_SIDE_MAPS = (np.array([[1, 0], [0, 1]]), np.array([[-1, 0], [0, 1]]), np.array([[0, 1], [1, 0]]),
              np.array([[0, -1], [-1, 0]]))


def reflect(scenario: Scenario, path: np.ndarray, src: int, dst: int) -> np.ndarray:
    """``path``, a search for the target of side ``src`` (0..3: west, east, south, north), mapped
    to side ``dst``: every move by the reflection that takes one side to the other (about the
    area's centre; a square area)."""
    if scenario.area_x_m != scenario.area_y_m:
        raise ValueError("reflecting a path between sides needs a square area")
    deltas = scenario.action_deltas_m
    # every map is its own inverse, so src -> west -> dst is one product
    moved = deltas @ (_SIDE_MAPS[dst % 4] @ _SIDE_MAPS[src % 4]).T
    index = [int(np.flatnonzero(np.all(np.isclose(deltas, d), axis=1))[0]) for d in moved]
    return np.asarray(index, dtype=np.int64)[np.asarray(path, dtype=np.int64)]


def _neighbours(path: np.ndarray, n_actions: int) -> np.ndarray:
    """Every path one edit away: a move changed, two neighbouring moves swapped, a move inserted
    (the last dropped) or removed (a stay appended)."""
    out = []
    horizon = len(path)
    for t in range(horizon):
        for a in range(n_actions):
            if a != path[t]:
                q = path.copy()
                q[t] = a
                out.append(q)
            out.append(np.concatenate([path[:t], [a], path[t:-1]]))
        if t + 1 < horizon and path[t] != path[t + 1]:
            q = path.copy()
            q[t], q[t + 1] = q[t + 1], q[t]
            out.append(q)
        out.append(np.concatenate([path[:t], path[t + 1:], [0]]))
    return np.array(out, dtype=np.int64)


def local_search(scenario: Scenario, path: np.ndarray, traj: np.ndarray, target: int,
                 max_rounds: int = 100) -> tuple[np.ndarray, float]:
    """Best-improvement hill climbing from ``path`` over :func:`_neighbours` on ``traj``; the
    final path and its value on ``traj``."""
    path = np.asarray(path, dtype=np.int64).copy()
    best = float(path_values(scenario, path[None], traj, target)[0])
    for _ in range(max_rounds):
        cand = _neighbours(path, scenario.n_actions)
        vals = np.concatenate([path_values(scenario, cand[i:i + 256], traj, target)
                               for i in range(0, len(cand), 256)])
        i = int(np.argmax(vals))
        if vals[i] <= best + 1e-12:
            break
        path, best = cand[i], float(vals[i])
    return path, best


def anneal(scenario: Scenario, path: np.ndarray, traj: np.ndarray, target: int, rng: np.random.Generator,
           iterations: int = 400, batch: int = 64, temperature: float = 0.05,
           cooling: float = 0.99) -> tuple[np.ndarray, float]:
    """Simulated annealing from ``path``: each iteration rewrites up to 5 consecutive moves of
    ``batch`` copies at random and moves to the best copy if it is better, or with probability
    ``exp(gain / temperature)`` if not; the best path seen and its value on ``traj``."""
    cur = np.asarray(path, dtype=np.int64).copy()
    cur_v = float(path_values(scenario, cur[None], traj, target)[0])
    best, best_v = cur.copy(), cur_v
    horizon = len(cur)
    for _ in range(iterations):
        cand = np.repeat(cur[None], batch, axis=0)
        for c in cand:
            t = int(rng.integers(0, horizon))
            n = min(int(rng.integers(1, 6)), horizon - t)
            c[t:t + n] = rng.integers(0, scenario.n_actions, size=n)
        vals = path_values(scenario, cand, traj, target)
        i = int(np.argmax(vals))
        if vals[i] > cur_v or rng.random() < math.exp((vals[i] - cur_v) / temperature):
            cur, cur_v = cand[i], float(vals[i])
            if cur_v > best_v:
                best, best_v = cur.copy(), cur_v
        temperature *= cooling
    return best, best_v


TARGET_SHARE = 0.85  # the share of P1 the study measures the ceiling against at N = 4, M = 4


#: The first line of ``python tools/...``'s help.
CLI_DESCRIPTION = 'The search ceiling at N = 4, M = 4: how much of P1 one pursuer per target can reach.'


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=CLI_DESCRIPTION, formatter_class=HelpFormatter)
    ap.add_argument("--train-episodes", type=int, default=3000, help="trajectories the paths are searched on")
    ap.add_argument("--train-seed", type=int, default=2024, help="seed of the trajectories the paths are searched on")
    ap.add_argument("--holdout", type=int, default=20000, help="further trajectories the paths are scored on")
    ap.add_argument("--holdout-seed", type=int, default=99, help="seed of the further trajectories")
    ap.add_argument("--anneal", type=int, default=400, help="annealing iterations per target")
    ap.add_argument("--seed", type=int, default=1, help="the annealing's random draws")
    provenance.add_result_options(ap)
    return ap


def _target_row(sc: Any, i: int, bases: list[np.ndarray], trajectories: tuple[Any, Any, Any],
                rng: np.random.Generator, iterations: int, kinds: tuple[str, ...]) -> dict[str, Any]:
    """Target ``i``'s paths (staying, the rule's, the sides' climbed, annealed, the best of them on
    the training trajectories) scored on the evaluation and holdout trajectories."""
    tr, ev, ho = trajectories
    names = sc.action_names
    tries = [local_search(sc, reflect(sc, b, k, i), tr, i) for k, b in enumerate(bases)]
    climbed, _ = max(tries, key=lambda pv: pv[1])
    annealed, _ = anneal(sc, climbed, tr, i, rng, iterations=iterations)
    annealed, _ = local_search(sc, annealed, tr, i)
    paths = np.stack([np.zeros(sc.horizon_steps, dtype=np.int64), bases[i], climbed, annealed])
    best = int(np.argmax(path_values(sc, paths, tr, i)))  # chosen on the training trajectories
    paths = np.concatenate([paths, paths[best:best + 1]])
    row: dict[str, Any] = {
        "target": i, "eval": dict(zip(kinds, path_values(sc, paths, ev, i).tolist(), strict=True)),
        "holdout": dict(zip(kinds, path_values(sc, paths, ho, i).tolist(), strict=True)),
        "best_path": [names[a] for a in paths[-1]]}
    return row


def main(argv: list[str] | None = None) -> int:
    from mav_sat.learning import heuristic
    from mav_sat.optimal import solve_episodes

    ap = _parser()
    args = ap.parse_args(argv)
    run = provenance.start_cli("search_ceiling", args, argv)
    cfg = {c.name: c for c in CONFIGS}["n4_m4"]
    sc = cfg.scenario()
    eval_eps = sample_episodes(sc, cfg.eval_episodes, EVAL_SEED)
    ev = eval_eps.trajectories(sc)
    tr = sample_episodes(sc, args.train_episodes, args.train_seed).trajectories(sc)
    ho = sample_episodes(sc, args.holdout, args.holdout_seed).trajectories(sc)
    t0 = time.process_time()
    p1 = solve_episodes(sc, eval_eps, method="auto", time_limit_s=cfg.time_limit_s, threads=1)
    ref_f, _ = heuristic.heuristic_scores(sc, eval_eps)
    rng = np.random.default_rng(args.seed)
    parts = heuristic.particles(sc)
    lines = [f"N = 4, M = 4, 50 m, T = 30, targets from all sides; {len(eval_eps)} evaluation episodes "
             f"(seed {EVAL_SEED}); P1 {p1.mean_f:.2f} ({', '.join(sorted(set(p1.status)))}); paths searched "
             f"on {args.train_episodes} other trajectories (seed {args.train_seed}); each cell: the value on "
             f"the evaluation episodes (on {args.holdout} further trajectories, seed {args.holdout_seed})",
             "", "| target (side) | stay at the start | reference rule's path | best of the four sides' paths, "
             "climbed | + annealing, climbed | best path (chosen on the training trajectories) |",
             "|---|---|---|---|---|---|"]
    kinds = ("stay", "base_rule", "sides_climbed", "annealing", "best")
    per_target = []
    bases = [base_rule_path(sc, i, parts, heuristic.DISCOUNT) for i in range(sc.n_targets)]
    for i in range(sc.n_targets):
        row = _target_row(sc, i, bases, (tr, ev, ho), rng, args.anneal, kinds)
        per_target.append(row)
        cells = " | ".join(f"{row['eval'][k]:.2f} ({row['holdout'][k]:.2f})" for k in kinds)
        lines.append(f"| {i} ({SIDES[i % len(SIDES)]}) | {cells} |")
        print(lines[-1], flush=True)
    total = {s: {k: float(sum(r[s][k] for r in per_target)) for k in kinds} for s in ("eval", "holdout")}
    lines.append("| sum | " + " | ".join(f"{total['eval'][k]:.2f} ({total['holdout'][k]:.2f})" for k in kinds) + " |")
    share = {s: {k: v / p1.mean_f for k, v in t.items()} for s, t in total.items()}
    lines.append("| sum / P1 | " + " | ".join(f"{share['eval'][k]:.1%} ({share['holdout'][k]:.1%})" for k in kinds)
                 + " |")
    lines += ["", f"85 % of P1: {TARGET_SHARE * p1.mean_f:.2f}. The reference team itself (particle seed "
              f"{heuristic.PARTICLE_SEED}) flies F {ref_f.mean():.2f} = {ref_f.mean() / p1.mean_f:.1%} of P1 on the "
              f"evaluation episodes. CPU {time.process_time() - t0:.0f} s."]
    print("\n".join(lines[-4:]))
    figures = {"p1_mean_f": p1.mean_f, "target_f": TARGET_SHARE * p1.mean_f, "reference_team_f": float(ref_f.mean()),
               "sum": total, "sum_to_p1": share,
               "per_target": per_target}
    config = {k: getattr(args, k) for k in ("train_episodes", "train_seed", "holdout", "holdout_seed", "anneal",
                                            "seed")}
    print(f"-> {provenance.write_result(run, figures, lines, args.results, config)}")
    return 0
