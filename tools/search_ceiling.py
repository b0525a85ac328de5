"""The search ceiling at N = 4, M = 4 (issue 15): how much of P1 one pursuer per target can reach.

For each target of the scaling study's N = 4, M = 4 configuration (targets from all sides), the
open-loop search path of the reference team's rule, the best of the four sides' rule paths mapped
to it by the square's symmetry and climbed, and the best path simulated annealing then finds
(mav_sat.experiments.search_ceiling), each scored as if the
target were tracked on every step after its first detection. Paths are searched on
``--train-episodes`` trajectories (seed ``--train-seed``) and scored on the scaling study's 500
evaluation episodes (seed 12345), where P1 is solved here too. The sum over targets, against P1
and against 85 % of P1, says whether the target is within reach of any team with the paper's
sensing that gives each target one pursuer.

    .venv/bin/python tools/search_ceiling.py [--train-episodes 3000] [--anneal 400]

Writes results/search_ceiling.json and .md (mav_sat.experiments.provenance).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mav_sat.experiments import provenance
from mav_sat.experiments.scaling import CONFIGS, EVAL_SEED
from mav_sat.experiments.search_ceiling import anneal, base_rule_path, local_search, path_values, reflect
from mav_sat.learning.episodes import sample_episodes

TARGET_SHARE = 0.85  # issue 15's target at N = 4, M = 4


def main(argv: list[str] | None = None) -> int:
    from mav_sat.experiments import heuristic
    from mav_sat.optimal import solve_episodes

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train-episodes", type=int, default=3000, help="trajectories the paths are searched on")
    ap.add_argument("--train-seed", type=int, default=2024)
    ap.add_argument("--anneal", type=int, default=400, help="annealing iterations per target")
    ap.add_argument("--seed", type=int, default=1, help="the annealing's random draws")
    provenance.add_result_options(ap)
    args = ap.parse_args(argv)
    run = provenance.start_cli("search_ceiling", args, argv)
    cfg = {c.name: c for c in CONFIGS}["n4_m4"]
    sc = cfg.scenario()
    eval_eps = sample_episodes(sc, cfg.eval_episodes, EVAL_SEED)
    ev = eval_eps.trajectories(sc)
    tr = sample_episodes(sc, args.train_episodes, args.train_seed).trajectories(sc)
    t0 = time.process_time()
    p1 = solve_episodes(sc, eval_eps, method="auto", time_limit_s=cfg.time_limit_s, threads=1)
    ref_f, _ = heuristic.heuristic_scores(sc, eval_eps)
    rng = np.random.default_rng(args.seed)
    parts = heuristic.particles(sc)
    lines = [f"N = 4, M = 4, 50 m, T = 30, targets from all sides; {len(eval_eps)} evaluation episodes "
             f"(seed {EVAL_SEED}); P1 {p1.mean_f:.2f} ({', '.join(sorted(set(p1.status)))}); paths searched "
             f"on {args.train_episodes} other trajectories (seed {args.train_seed})",
             "", "| target (side) | stay at the start | reference rule's path | best of the four sides' paths, "
             "climbed | + annealing, climbed | best path (chosen on the training trajectories) |",
             "|---|---|---|---|---|---|"]
    per_target = []
    bases = [base_rule_path(sc, i, parts, heuristic.DISCOUNT) for i in range(sc.n_targets)]
    for i in range(sc.n_targets):
        stay = np.zeros((1, sc.horizon_steps), dtype=np.int64)
        base = bases[i]
        tries = [local_search(sc, reflect(sc, b, k, i), tr, i) for k, b in enumerate(bases)]
        climbed, _ = max(tries, key=lambda pv: pv[1])
        annealed, _ = anneal(sc, climbed, tr, i, rng, iterations=args.anneal)
        annealed, _ = local_search(sc, annealed, tr, i)
        paths = np.stack([stay[0], base, climbed, annealed])
        on_eval = path_values(sc, paths, ev, i)
        on_train = path_values(sc, paths, tr, i)
        best = int(np.argmax(on_train))  # chosen on the training trajectories, scored on the others
        names = sc.action_names
        per_target.append({"target": i, "stay": on_eval[0], "base_rule": on_eval[1], "sides_climbed": on_eval[2],
                           "annealing": on_eval[3], "best_by_train": on_eval[best],
                           "best_path": [names[a] for a in paths[best]]})
        side = ("west", "east", "south", "north")[i % 4]
        lines.append(f"| {i} ({side}) | {on_eval[0]:.2f} | {on_eval[1]:.2f} | {on_eval[2]:.2f} | {on_eval[3]:.2f} | "
                     f"{on_eval[best]:.2f} |")
        print(lines[-1], flush=True)
    total = {k: float(sum(r[k] for r in per_target)) for k in ("stay", "base_rule", "sides_climbed", "annealing",
                                                                "best_by_train")}
    lines.append(f"| sum | {total['stay']:.2f} | {total['base_rule']:.2f} | {total['sides_climbed']:.2f} | "
                 f"{total['annealing']:.2f} | {total['best_by_train']:.2f} |")
    lines.append(f"| sum / P1 | {total['stay'] / p1.mean_f:.1%} | {total['base_rule'] / p1.mean_f:.1%} | "
                 f"{total['sides_climbed'] / p1.mean_f:.1%} | {total['annealing'] / p1.mean_f:.1%} | "
                 f"{total['best_by_train'] / p1.mean_f:.1%} |")
    lines += ["", f"85 % of P1: {TARGET_SHARE * p1.mean_f:.2f}. The reference team itself (particle seed "
              f"{heuristic.PARTICLE_SEED}) flies F {ref_f.mean():.2f} = {ref_f.mean() / p1.mean_f:.1%} of P1 on these "
              f"episodes. CPU {time.process_time() - t0:.0f} s."]
    print("\n".join(lines[-4:]))
    figures = {"p1_mean_f": p1.mean_f, "target_f": TARGET_SHARE * p1.mean_f, "reference_team_f": float(ref_f.mean()),
               "sum": total, "sum_to_p1": {k: v / p1.mean_f for k, v in total.items()}, "per_target": per_target}
    config = {k: getattr(args, k) for k in ("train_episodes", "train_seed", "anneal", "seed")}
    print(f"-> {provenance.write_result(run, figures, lines, args.results, config)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
