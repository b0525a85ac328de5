"""``mav-sat evaluate``: the greedy policy's score F on sampled or given episodes.

With ``--save FILE.rrd`` / ``--rerun-connect [ADDR]`` (``mav_sat.viz``) the first
``--record-episodes`` episodes are also recorded for rerun the way a flight is (label ``sim``),
and with ``--record-p1`` P1's trajectories beside them (label ``p1``).

With ``--p1`` P1 (the optimum with known target trajectories, ``mav_sat.optimal``) is solved
on the same episodes, from the policy's own scenario, and reported beside F with the ratio
``mean F / mean P1`` (``p1_mean_f``, ``p1_per_episode_f``, ``f_over_p1`` in ``--json``). P1
uses ``method="auto"``: the certified DP where it applies, else the MILP with
``--p1-time-limit-s`` seconds per episode (then P1 is the best incumbent, a lower bound on the
optimum, and ``p1_gap_max`` says how far it may be from it).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

HELP = "score a policy file's greedy team on episodes (sampled from a seed, or an episodes file)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--policy", type=Path, required=True, help="policy file (.npz)")
    p.add_argument("--episodes", type=int, default=None, metavar="K",
                   help="number of episodes to sample (default 1000)")
    p.add_argument("--seed", type=int, default=None, help="seed of the sampled episodes (default 12345)")
    p.add_argument("--episodes-file", type=Path, default=None, metavar="FILE",
                   help="JSON episodes file instead of sampled episodes")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    from mav_sat.viz import add_recording_args

    add_recording_args(p)
    p.add_argument("--record-episodes", type=int, default=3, metavar="K",
                   help="with --save/--rerun-connect: record the first K episodes")
    p.add_argument("--record-p1", action="store_true",
                   help="with --save/--rerun-connect: also record P1 (optimum, known trajectories) on them")
    p.add_argument("--p1", action="store_true",
                   help="also solve P1 (optimum, known trajectories) on the same episodes, from the "
                        "policy's scenario, and report F / P1")
    p.add_argument("--p1-time-limit-s", type=float, default=2.0, metavar="S",
                   help="with --p1: MILP time limit per episode (s), for episodes without the DP certificate")


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from mav_sat.errors import UsageError, user_values
    from mav_sat.experiments.studies.paper import paper_value
    from mav_sat.learning.episodes import resolve_episodes
    from mav_sat.learning.training import evaluate_policy
    from mav_sat.policy import load_policy

    if args.episodes is not None and args.episodes < 1:
        raise UsageError(f"--episodes must be >= 1, got {args.episodes}")
    from mav_sat.viz import options_from_args

    if args.record_episodes < 1:
        raise UsageError(f"--record-episodes must be >= 1, got {args.record_episodes}")
    if not args.p1_time_limit_s > 0:
        raise UsageError(f"--p1-time-limit-s must be > 0 s, got {args.p1_time_limit_s}")
    rec_options = options_from_args(args)
    policy = load_policy(args.policy)
    with user_values():
        episodes = resolve_episodes(policy.scenario, args.episodes, args.seed, args.episodes_file)
    f = evaluate_policy(policy, episodes)
    recorded = _record(rec_options, policy, episodes, args.record_episodes, args.record_p1)
    n = policy.scenario.n_agents
    paper = paper_value(n, policy.reward) if policy.scenario.n_targets == 2 else None
    result: dict[str, Any] = {
        "policy": str(args.policy), "agents": n, "targets": policy.scenario.n_targets,
        "reward": policy.reward, "mean_f": float(np.mean(f)), "std_f": float(np.std(f)),
        "n_episodes": int(f.size), "max_f": policy.scenario.max_f,
        "per_episode_f": [float(v) for v in f],
        "episodes_source": str(args.episodes_file) if args.episodes_file else
        {"seed": 12345 if args.seed is None else args.seed},
        "paper_mean_f": paper[0] if paper else None, "paper_std_f": paper[1] if paper else None,
    }
    p1 = _p1(policy, episodes, f, args.p1_time_limit_s) if args.p1 else None
    if p1:
        result.update(p1)
    if recorded:
        result["recording"] = recorded
    if args.json:
        print(json.dumps(result))
        return 0
    line = (f"{args.policy}: N={n} M={policy.scenario.n_targets} reward {policy.reward}: "
            f"F = {result['mean_f']:.2f} ± {result['std_f']:.2f} over {f.size} episodes "
            f"(max {policy.scenario.max_f})")
    print(line)
    if paper:
        print(f"  paper, Table 1 (N={n}, {policy.reward}): {paper[0]:.2f} ± {paper[1]:.2f} "
              f"(std over 20 training runs)")
    if p1:
        ratio = p1["f_over_p1"]
        print(f"  P1 (optimum, known trajectories) on the same episodes: {p1['p1_mean_f']:.2f} "
              f"({p1['p1_method']}, max gap {100 * p1['p1_gap_max']:.2f} %); "
              + (f"F / P1 = {100 * ratio:.1f} %" if ratio is not None else "F / P1 undefined (P1 = 0)"))
    if recorded:
        print(f"  recorded {recorded['episodes']} episode(s) ({', '.join(recorded['labels'])})"
              + (f": open it with  rerun {recorded['save']}" if recorded.get("save") else ""))
    return 0


def _p1(policy, episodes, f, time_limit_s: float) -> dict:
    """P1 on ``episodes`` from ``policy``'s scenario, and the ratio of the mean F to it."""
    import numpy as np

    from mav_sat.optimal import solve_episodes

    r = solve_episodes(policy.scenario, episodes, method="auto", time_limit_s=time_limit_s, threads=1)
    n_milp = sum(m == "milp" for m in r.method)
    return {"p1_mean_f": r.mean_f, "p1_std_f": r.std_f,
            "p1_per_episode_f": [float(v) for v in r.per_episode_f],
            "p1_method": "dp" if n_milp == 0 else f"dp + milp ({n_milp} episodes)",
            "p1_n_optimal": int(sum(s == "optimal" for s in r.status)),
            "p1_gap_max": float(r.gap.max()), "p1_time_limit_s": time_limit_s,
            "f_over_p1": float(np.mean(f)) / r.mean_f if r.mean_f > 0 else None}


def _record(options, policy, episodes, k: int, with_p1: bool) -> dict | None:
    """Record the first ``k`` episodes (and P1 on them) if a recording is asked for."""
    from mav_sat.viz import record_greedy_episodes, record_optimal_episodes, start

    rec = start(options)
    if rec is None:
        return None
    k = min(k, len(episodes))
    with rec:
        labels = ["sim"]
        f_sim = record_greedy_episodes(rec, policy, episodes, label="sim", max_episodes=k, blueprint=False)
        titles = {"sim": f"simulator: greedy N={policy.n_agents} {policy.reward} policy, F = "
                         + ", ".join(f"{v:g}" for v in f_sim)}
        if with_p1:
            res = record_optimal_episodes(rec, policy.scenario, episodes, label="p1", max_episodes=k,
                                          blueprint=False)
            labels.append("p1")
            titles["p1"] = "P1 (known trajectories), F = " + ", ".join(f"{v:g}" for v in res.per_episode_f)
        rec.send_blueprint(labels, q_label="sim", titles=titles)
    return {"episodes": k, "labels": labels, "recording_id": rec.recording_id,
            "save": str(options.save_path) if options.save_path else None}
