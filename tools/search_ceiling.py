"""The search ceiling at N = 4, M = 4 (issue 15): how much of P1 one pursuer per target can reach.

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
import time

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.studies.scaling import CONFIGS, EVAL_SEED
from mav_sat.experiments.studies.search_ceiling import anneal, base_rule_path, local_search, path_values, reflect
from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.scenario import SIDES

TARGET_SHARE = 0.85  # issue 15's target at N = 4, M = 4


def main(argv: list[str] | None = None) -> int:
    from mav_sat.learning import heuristic
    from mav_sat.optimal import solve_episodes

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--train-episodes", type=int, default=3000, help="trajectories the paths are searched on")
    ap.add_argument("--train-seed", type=int, default=2024, help="seed of the trajectories the paths are searched on")
    ap.add_argument("--holdout", type=int, default=20000, help="further trajectories the paths are scored on")
    ap.add_argument("--holdout-seed", type=int, default=99, help="seed of the further trajectories")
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
    names = sc.action_names
    per_target = []
    bases = [base_rule_path(sc, i, parts, heuristic.DISCOUNT) for i in range(sc.n_targets)]
    for i in range(sc.n_targets):
        tries = [local_search(sc, reflect(sc, b, k, i), tr, i) for k, b in enumerate(bases)]
        climbed, _ = max(tries, key=lambda pv: pv[1])
        annealed, _ = anneal(sc, climbed, tr, i, rng, iterations=args.anneal)
        annealed, _ = local_search(sc, annealed, tr, i)
        paths = np.stack([np.zeros(sc.horizon_steps, dtype=np.int64), bases[i], climbed, annealed])
        best = int(np.argmax(path_values(sc, paths, tr, i)))  # chosen on the training trajectories
        paths = np.concatenate([paths, paths[best:best + 1]])
        row = {"target": i, "eval": dict(zip(kinds, path_values(sc, paths, ev, i).tolist(), strict=True)),
               "holdout": dict(zip(kinds, path_values(sc, paths, ho, i).tolist(), strict=True)),
               "best_path": [names[a] for a in paths[-1]]}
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


if __name__ == "__main__":
    from mav_sat.errors import run_command

    raise SystemExit(run_command("tools/search_ceiling.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
