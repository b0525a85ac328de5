"""Benchmark of P1 (mav_sat.optimal) on the paper's scenario.

Times, in one run on the same machine:

* the fast path (certified per-target DP) on ``--episodes`` paper episodes, N = 2 and 4;
* the MILP route (path model with DP pricing, arc-flow fallback) on ``--milp-episodes``
  episodes, with and without the DP incumbent: median, p90, max per episode;
* the arc-flow MILP alone, cold, on ``--arcs-episodes`` episodes: the plain formulation
  the others are measured against;
* the MILP route with fewer agents than targets (all-sides entry), where no DP applies;

and prints each figure also as a ratio to the fast path's per-episode time, so numbers from
machines of different speed can be compared. Every run also checks that the methods agree.

    .venv/bin/python tools/bench_optimal.py [--one-core] [--episodes 1000] [--milp-episodes 30]

Writes results/bench_optimal.json and .md (mav_sat.experiments.harness.provenance).
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.scenario import Scenario, paper_scenario
from mav_sat.optimal import solve_episodes


def per_episode_times(sc, eps, **kw) -> tuple[np.ndarray, np.ndarray, list[str], float]:
    """Wall time, F and status per episode, solving one episode at a time; total CPU time."""
    times, fs, status = [], [], []
    c0 = time.process_time()
    for e in range(len(eps)):
        t0 = time.perf_counter()
        r = solve_episodes(sc, eps[e], **kw)
        times.append(time.perf_counter() - t0)
        fs.append(int(r.per_episode_f[0]))
        status.append(r.status[0])
    return np.array(times), np.array(fs), status, time.process_time() - c0


def timing(t: np.ndarray, ref_s: float) -> dict[str, float]:
    """Median, p90 and max per-episode wall time (s) and each as a ratio to ``ref_s``."""
    med, p90, mx = float(np.median(t)), float(np.percentile(t, 90)), float(t.max())
    return {"median_s": med, "p90_s": p90, "max_s": mx, "median_to_dp": med / ref_s, "p90_to_dp": p90 / ref_s,
            "max_to_dp": mx / ref_s}


def summary(name: str, t: np.ndarray, ref_s: float) -> str:
    med, p90, mx = np.median(t), np.percentile(t, 90), t.max()
    return (f"{name:<34} median {med * 1e3:8.1f} ms  p90 {p90 * 1e3:8.1f} ms  max {mx * 1e3:8.1f} ms"
            f"   (x{med / ref_s:,.0f} / x{p90 / ref_s:,.0f} / x{mx / ref_s:,.0f} the DP per episode)")


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--episodes", type=int, default=1000, help="episodes for the fast path")
    ap.add_argument("--milp-episodes", type=int, default=30, help="episodes for the MILP route")
    ap.add_argument("--arcs-episodes", type=int, default=5, help="episodes for the plain arc-flow MILP")
    ap.add_argument("--hard-episodes", type=int, default=10,
                    help="episodes per fewer-agents-than-targets case (N=2, M=3 and N=3, M=4)")
    ap.add_argument("--seed", type=int, default=12345, help="seed of the sampled episodes")
    ap.add_argument("--one-core", action="store_true", help="pin this process to one CPU")
    ap.add_argument("--threads", type=int, default=1, help="HiGHS threads")
    provenance.add_result_options(ap)
    return ap


def _dp_reference(args: argparse.Namespace, figures: dict[str, dict[str, object]],
                  lines: list[str]) -> dict[int, tuple[Any, float]]:
    """The certified DP on ``--episodes`` episodes for N = 2 and 4: the reference of every ratio."""
    ref: dict[int, tuple[Any, float]] = {}
    for n, paper in ((2, 46.67), (4, 46.65)):
        sc = paper_scenario(n)
        eps = sample_episodes(sc, args.episodes, args.seed)
        t0, c0 = time.perf_counter(), time.process_time()
        res = solve_episodes(sc, eps, method="dp")
        dt, cpu = time.perf_counter() - t0, time.process_time() - c0
        ref[n] = (res, dt)
        figures[f"dp_n{n}"] = {"episodes": args.episodes, "wall_s": dt, "cpu_s": cpu,
                               "per_episode_s": dt / args.episodes, "p1_mean_f": res.mean_f,
                               "p1_std_f": res.std_f, "paper_p1_mean_f": paper,
                               "certified_optimal": sum(s == "optimal" for s in res.status)}
        lines.append(f"fast path N={n}: {args.episodes} episodes in {dt:.2f} s wall, {cpu:.2f} s CPU "
              f"({dt / args.episodes * 1e3:.2f} ms per episode); P1 mean {res.mean_f:.3f} "
              f"+- {res.std_f:.3f} (std over episodes; paper {paper}); certified optimal: "
              f"{sum(s == 'optimal' for s in res.status)}/{len(eps)}")
        print(lines[-1])
    return ref


def _hard_cases(args: argparse.Namespace, per_ep: float, figures: dict[str, dict[str, object]],
                lines: list[str]) -> None:
    # fewer agents than targets: the per-target DP does not apply, the MILP route must work
    for n_h, m_h in ((2, 3), (3, 4)):
        if not args.hard_episodes:
            break
        sc_h = Scenario(n_agents=n_h, n_targets=m_h, target_entry="all_sides")
        eps_h = sample_episodes(sc_h, args.hard_episodes, args.seed)
        t0 = time.perf_counter()
        res = solve_episodes(sc_h, eps_h, method="milp", threads=args.threads)
        dt = time.perf_counter() - t0
        models = {k: res.milp_model.count(k) for k in sorted(set(res.milp_model))}
        figures[f"milp_route_n{n_h}_m{m_h}"] = {"episodes": len(eps_h), **timing(np.asarray(res.solve_s), per_ep),
                                                "total_s": dt, "models": models, "p1_mean_f": res.mean_f,
                                                "optimal": sum(s == "optimal" for s in res.status)}
        lines.append(summary(f"MILP route N={n_h} M={m_h} ({len(eps_h)} ep)", res.solve_s, per_ep)
              + f"\n{'':<34} total {dt:.2f} s; optimal {sum(s == 'optimal' for s in res.status)}/"
              f"{len(eps_h)}; settled by {models}; mean P1 {res.mean_f:.2f}")
        print(lines[-1])


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    run = provenance.start_cli("bench_optimal", args, argv)
    figures: dict[str, dict[str, object]] = {}
    lines: list[str] = []
    if args.one_core and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    lines.append(f"cpus available to this process: {len(os.sched_getaffinity(0))}; HiGHS threads {args.threads}; "
                 f"load average {os.getloadavg()[0]:.1f} (other processes slow wall times; CPU time is not)")
    print(lines[-1])

    ref = _dp_reference(args, figures, lines)
    n = 4
    sc = paper_scenario(n)
    dp_res, dp_s = ref[n]
    per_ep = dp_s / args.episodes
    k = min(args.milp_episodes, args.episodes)
    eps = sample_episodes(sc, args.episodes, args.seed)[:k]
    rows = []
    for n_m in (2, 4) if k else ():
        for name, kw in (("MILP route, DP incumbent", {}), ("MILP route, cold", {"warm_start": False})):
            t, f, st, cpu = per_episode_times(paper_scenario(n_m), eps, method="milp", threads=args.threads,
                                              **kw)
            agree = np.array_equal(f, ref[n_m][0].per_episode_f[:k]) and all(s == "optimal" for s in st)
            key = f"milp_{'warm' if 'warm_start' not in kw else 'cold'}_n{n_m}"
            figures[key] = {"episodes": k, **timing(t, per_ep), "mean_cpu_s": cpu / k, "agrees_with_dp": agree}
            rows.append(summary(f"{name} (N={n_m}, {k} ep)", t, per_ep)
                        + f"  mean CPU {cpu / k * 1e3:.1f} ms" + ("" if agree else "  DISAGREES WITH DP"))
    ka = min(args.arcs_episodes, k)
    if ka:
        t, f, st, cpu = per_episode_times(sc, eps[:ka], method="milp", milp_model="arcs",
                                          warm_start=False, threads=args.threads)
        agree = np.array_equal(f, dp_res.per_episode_f[:ka]) and all(s == "optimal" for s in st)
        figures[f"arcs_cold_n{n}"] = {"episodes": ka, **timing(t, per_ep), "mean_cpu_s": cpu / ka,
                                      "agrees_with_dp": agree}
        rows.append(summary(f"arc-flow MILP, cold (N={n}, {ka} ep)", t, per_ep)
                    + f"  mean CPU {cpu / ka * 1e3:.1f} ms"
                    + ("" if agree else "  DISAGREES WITH DP"))
    lines.append(f"reference: fast path N={n}, {per_ep * 1e3:.2f} ms per episode (ratios below: x this)")
    lines += rows
    print("\n".join(lines[-1 - len(rows):]))
    _hard_cases(args, per_ep, figures, lines)
    config = {k: getattr(args, k) for k in ("episodes", "milp_episodes", "arcs_episodes", "hard_episodes", "seed",
                                            "one_core", "threads")}
    print(f"-> {provenance.write_result(run, figures, lines, args.results, config)}")
    return 0

