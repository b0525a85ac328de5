"""The scaling study's report: ``scaling.md`` and its two figures (F against P1, step costs).

Reads the rows and costs :mod:`mav_sat.experiments.studies.scaling` computed; writes files atomically.
Never imports MAVLink code.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.fileio import atomic_write_bytes, atomic_write_text

NOTES = [
    "Every configuration is trained with the paper's hyper-parameters and tile coder (25 m length "
    "tiles, 2^6 rows per tiling); nothing is tuned for larger N, M or areas. Cut for time: tuning, "
    "more seeds than two, and reward G beyond the two M = 2 rows.",
    "All rows use 100,000 training episodes (none was shortened). The 100 m x 100 m, T = 60 row is "
    "the weak one: learned F is far below P1 and not far above every agent staying at the centre. "
    "Likely causes, not tested (cut for time): 25 m tiles and decays chosen for a 50 m area and "
    "T = 30, and twice the steps per episode in the same 100,000-episode budget.",
    "P1 uses the DP fast path wherever N >= M (all agents start together); the N = 2, M = 4 row has "
    "no fast path and is solved by the MILP (path model with column generation, then arc-flow) with a "
    "2 s limit per episode and one HiGHS thread; its mean and maximum relative gaps are in the table, "
    "and where an episode hit the limit its F is the incumbent, so P1 there is a lower bound on the "
    "optimum (the bound column of runs/scaling/summary.json gives the upper bound).",
    "Costs are CPU time, so they hold under load; wall times (train time, study time) were measured "
    "on the shared 2-core machine and include waiting for the CPU.",
    "Memory per agent is the weight table only (what a companion computer holds per pursuer); the "
    "8-agent policy files policies/n8_*.npz are about 1.1 MB compressed.",
]


def plot_f(rows: list[dict[str, Any]], out: Path, eval_seed: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [f"N={r['n']} M={r['m']}\n{r['reward']}" + ("\n100 m, T=60" if r["area_m"] != 50 else "")
              for r in rows]
    x = np.arange(len(rows))
    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(10, 7.5), dpi=110, sharex=True,
                                  gridspec_kw={"height_ratios": [2, 1]})
    ax.bar(x - 0.2, [r["p1_mean"] for r in rows], 0.4, color="0.55", label="P1 (optimum, targets known)")
    ax.bar(x + 0.2, [r["f_mean"] for r in rows], 0.4, color="C0",
           yerr=[r["f_std_seeds"] for r in rows], capsize=3, label="learned team (mean over seeds, ± std)")
    ax.plot(x, [r["max_f"] for r in rows], "k_", ms=22, mew=2, label="max F = M x T")
    ax.plot(x + 0.2, [r["stay_f"] for r in rows], "rv", ms=7, label="every agent stays at the start")
    ax.set_ylabel("F (targets detected, summed over steps)")
    ax.set_title(f"Learned F against P1, {rows[0]['eval_episodes']} evaluation episodes (seed {eval_seed})")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    ax2.bar(x, [100 * r["ratio"] for r in rows], 0.5, color="C1")
    for xi, r in zip(x, rows, strict=True):
        ax2.text(xi, 100 * r["ratio"] + 1, f"{100 * r['ratio']:.0f}", ha="center", fontsize=8)
    ax2.set_ylabel("learned F / P1 (%)")
    ax2.set_ylim(0, 110)
    ax2.grid(axis="y", alpha=0.3)
    ax2.set_xticks(x)
    ax2.set_xticklabels(labels, fontsize=8)
    ax2.set_xlabel("configuration (N pursuers, M targets, reward; 50 m x 50 m, T = 30 unless noted)")
    fig.tight_layout()
    _save(fig, out)
    plt.close(fig)


def plot_cost(costs: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    ns_all = sorted({c["n"] for c in costs})
    for i, m in enumerate(sorted({c["m"] for c in costs})):
        cs = sorted((c for c in costs if c["m"] == m), key=lambda c: c["n"])
        ns = [c["n"] for c in cs]
        a1.plot(ns, [1e6 * c["env_step_s_per_agent_step"] for c in cs], "o-", color=f"C{i}", label=f"M = {m}")
        a2.plot(ns, [1e6 * c["train_step_s_per_agent_step"] for c in cs], "o-", color=f"C{i}", label=f"M = {m}")
    for a, t in ((a1, f"environment step (SearchTrackSim.step, batch {costs[0]['env_batch']})"),
                 (a2, "training step (compiled train_chunk)")):
        a.set_xscale("log", base=2)
        a.set_xticks(ns_all)
        a.set_xticklabels([str(n) for n in ns_all])
        a.set_xlabel("number of pursuers N")
        a.set_ylabel("CPU time per agent-step (µs)")
        a.set_title(t, fontsize=10)
        a.set_ylim(bottom=0)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, out)
    plt.close(fig)


def write_md(rows: list[dict[str, Any]], costs: list[dict[str, Any]], out: Path, meta: dict[str, Any]) -> None:
    """``scaling.md``: the F-against-P1 table, the cost table, notes; ``meta`` names the run
    (command, commit, times, load, the evaluation episodes' ``eval_seed``)."""
    L = ["# Scaling study (issue 7)", "",
         f"Command: `{meta['command']}` (commit {meta['commit']}). Study time: {meta['wall_s']:.0f} s wall, "
         f"{meta['cpu_s']:.0f} s CPU (the tool and its workers), on {meta['jobs']} worker processes of a "
         f"{meta.get('cores', '?')}-core "
         "machine shared with other engineers (1-minute load average "
         f"{_load(meta, 'load_avg_1min_start')} at the start, {_load(meta, 'load_avg_1min_end')} at the end; "
         "wall times include waiting for the CPU). Per-task results (sweep engine, one JSON file per task): "
         f"`{meta['work']}/{{train,p1,cost}}/`.", "",
         "## Learned F against P1", "",
         "Method: the paper's method unchanged (tile coding, 64 tilings, 2^6 rows per tiling and agent, "
         "paper hyper-parameters), trained for the episodes shown, seeds as listed; each seed's greedy "
         f"team is scored on the same {rows[0]['eval_episodes'] if rows else '?'} evaluation episodes "
         f"(seed {meta['eval_seed']}), and P1 is solved on those episodes with `solve_episodes(method=\"auto\")`: "
         "the DP where it is certified (all agents start together and N >= M), the MILP with a per-episode "
         "time limit otherwise. Targets enter west/east for M = 2 (the paper) and from all four sides "
         "(`target_entry=\"all_sides\"`) for M > 2. Agents start at the centre of the area.", "",
         "| N | M | area, T | entry | reward | episodes x seeds | learned F (mean ± std over seeds) | "
         "per seed | all stay at start | P1 | learned / P1 | P1 method | P1 gap (mean / max) | max F | "
         "train time per seed (wall / CPU) | P1 time |",
         "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        meth = "DP" if r["n_milp"] == 0 else (f"MILP ({r['n_milp']} episodes, limit {r['time_limit_s']:g} s, "
                                             f"{r['n_optimal']} proven optimal)"
                                            if r["n_milp"] == r["eval_episodes"]
                                            else f"DP + MILP for {r['n_milp']} episodes")
        L.append(f"| {r['n']} | {r['m']} | {r['area_m']:g} m, {r['horizon']} | {r['entry']} | {r['reward']} | "
                 f"{r['episodes']:,} x {len(r['seeds'])} | {r['f_mean']:.2f} ± {r['f_std_seeds']:.2f} | "
                 f"{', '.join(f'{v:.2f}' for v in r['f_seeds'])} | {r['stay_f']:.2f} | {r['p1_mean']:.2f} | "
                 f"{100 * r['ratio']:.1f} % | {meth} | {100 * r['gap_mean']:.2f} % / {100 * r['gap_max']:.2f} % | "
                 f"{r['max_f']} | {r['train_wall_s']:.1f} s / {r['train_cpu_s']:.1f} s | {r['p1_wall_s']:.1f} s |")
    L += ["", "P1 >= learned F on every episode and seed: "
          + ("yes" if all(r["p1_ge_f_all"] for r in rows) else
             "NO for " + ", ".join(r["config"] for r in rows if not r["p1_ge_f_all"])) + ".", "",
          "![F against P1](scaling_f.png)", "",
          "## Cost of a step and memory per agent", "",
          "CPU time (`time.process_time`) per agent-step on the paper's area (50 m x 50 m, T = 30), "
          "targets from all sides for M > 2. Environment: `SearchTrackSim.step` (numpy, reward D) on a batch of "
          f"{costs[0]['env_batch'] if costs else '?'} episodes, 3 batches of whole episodes, random legal actions "
          "(choosing them is not timed). Training: the compiled kernel `train_chunk` (reward D, "
          f"{costs[0]['train_episodes'] if costs else '?'} episodes after a warm-up call), which includes "
          "features, tile hashing, epsilon-greedy selection and the updates. Memory per agent: one agent's "
          "weight table, rows x actions x 4 bytes (float32), which does not depend on N or M (the state has "
          "fixed size: quadrant counts and distances).", "",
          "| N | M | env step (µs / agent-step) | training step (µs / agent-step) | weights per agent |",
          "|---|---|---|---|---|"]
    for c in sorted(costs, key=lambda c: (c["n"], c["m"])):
        L.append(f"| {c['n']} | {c['m']} | {1e6 * c['env_step_s_per_agent_step']:.3f} | "
                 f"{1e6 * c['train_step_s_per_agent_step']:.3f} | {c['weights_bytes_per_agent'] / 1024:.0f} KiB |")
    L += ["", "![cost per agent-step](scaling_cost.png)", ""]
    auto = [f"{r['config']} {r['reward']}: the seeds differ by {max(r['f_seeds']) - min(r['f_seeds']):.1f} "
            f"(per seed {', '.join(f'{v:.2f}' for v in r['f_seeds'])}): one seed fell into a poor policy."
            for r in rows if max(r["f_seeds"]) - min(r["f_seeds"]) > 5]
    L += ["## Notes and cuts", ""] + [f"- {n}" for n in NOTES + auto + meta["notes"]] + [""]
    atomic_write_text(out, "\n".join(L))


def _save(fig: Any, out: Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(out, buf.getvalue())


def _load(meta: dict[str, Any], key: str) -> str:
    v = meta.get(key)
    return f"{v:.2f}" if isinstance(v, (int, float)) else "not recorded"
