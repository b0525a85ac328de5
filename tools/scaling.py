"""Scaling study (issue 7): learned F against P1, step costs and memory as N and M grow.

For each configuration of ``CONFIGS`` this trains the paper's method (tile-coded independent
Q-learning) for a few seeds, scores every seed's greedy team on fixed evaluation episodes
(seed 12345) and solves P1 on the same episodes (``mav_sat.optimal.solve_episodes``,
method "auto": the DP where it is certified, else the MILP with a per-episode time limit and
its reported gap). It also times one environment step (``SearchTrackSim.step`` on a batch)
and one training step (the compiled ``train_chunk``) per agent-step for N in {2, 4, 8, 16}
and M in {2, 4, 8}, and records the weight memory per agent.

Every finished unit of work is one JSON line under ``--work`` (``rows.jsonl``,
``costs.jsonl``); a rerun skips what is there, so a killed study resumes. Work runs on
``--jobs`` processes. At the end it writes ``results/scaling.md`` and ``results/scaling_*.png``.

    python tools/scaling.py --jobs 2
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoderConfig

EVAL_SEED = 12345


@dataclass(frozen=True)
class Config:
    """One row of the F-against-P1 table."""

    name: str
    n: int
    m: int
    rewards: tuple[str, ...] = ("D",)
    area_m: float = 50.0
    horizon: int = 30
    episodes: int = 100_000
    seeds: tuple[int, ...] = (1, 2)
    eval_episodes: int = 500
    time_limit_s: float = 2.0
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def entry(self) -> str:
        return "all_sides" if self.m > 2 else "west_east"

    def scenario(self) -> Scenario:
        half = self.area_m / 2.0
        return Scenario(n_agents=self.n, n_targets=self.m, area_x_m=self.area_m, area_y_m=self.area_m,
                        agent_start_m=(half, half), horizon_steps=self.horizon, target_entry=self.entry,
                        **self.extra)


CONFIGS = [
    Config("n2_m2", 2, 2, rewards=("D", "G")),
    Config("n4_m2", 4, 2, rewards=("D", "G")),
    Config("n2_m4", 2, 4),  # N < M: no DP fast path, P1 by MILP
    Config("n4_m4", 4, 4),
    Config("n8_m2", 8, 2),
    Config("n8_m4", 8, 4),
    Config("n16_m8", 16, 8),
    Config("n8_m4_100m_t60", 8, 4, area_m=100.0, horizon=60),
]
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
COST_NS = (2, 4, 8, 16)
COST_MS = (2, 4, 8)


# -- units of work ------------------------------------------------------------------------
def train_and_score(cfg: Config, reward: str, seed: int, eval_episodes: int | None = None) -> dict[str, Any]:
    """Train one seed of ``cfg`` with ``reward``; greedy F on the evaluation episodes."""
    from mav_sat.learning.training import TrainConfig, Trainer, evaluate_policy

    sc = cfg.scenario()
    n_eval = eval_episodes or cfg.eval_episodes
    tc = TrainConfig(reward=reward, episodes=cfg.episodes, seed=seed, eval_every=cfg.episodes,
                     eval_episodes=50, chunk_episodes=min(1000, cfg.episodes))
    t0, c0 = time.perf_counter(), time.process_time()
    trainer = Trainer(sc, tc, TileCoderConfig())
    st = trainer.run()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    pol = trainer.policy(st)
    f = evaluate_policy(pol, sample_episodes(sc, n_eval, EVAL_SEED))
    return {"kind": "train", "config": cfg.name, "reward": reward, "seed": seed, "episodes": cfg.episodes,
            "f_mean": float(f.mean()), "f_std": float(f.std()), "per_episode_f": f.astype(int).tolist(),
            "train_wall_s": round(wall, 2), "train_cpu_s": round(cpu, 2),
            "weights_bytes_per_agent": int(st.weights[0].nbytes)}


def solve_p1(cfg: Config, eval_episodes: int | None = None) -> dict[str, Any]:
    """P1 of ``cfg`` on the evaluation episodes (DP where certified, else MILP)."""
    from mav_sat.optimal import solve_episodes

    sc = cfg.scenario()
    ep = sample_episodes(sc, eval_episodes or cfg.eval_episodes, EVAL_SEED)
    t0, c0 = time.perf_counter(), time.process_time()
    r = solve_episodes(sc, ep, method="auto", time_limit_s=cfg.time_limit_s, threads=1)
    methods = sorted(set(r.method))
    return {"kind": "p1", "config": cfg.name, "p1_mean": r.mean_f, "p1_std": r.std_f,
            "per_episode_p1": r.per_episode_f.astype(int).tolist(), "bound_mean": float(r.bound.mean()),
            "gap_mean": float(r.gap.mean()), "gap_max": float(r.gap.max()),
            "n_optimal": sum(s == "optimal" for s in r.status), "n_episodes": len(ep),
            "n_milp": sum(mm == "milp" for mm in r.method), "methods": methods,
            "time_limit_s": cfg.time_limit_s, "p1_wall_s": round(time.perf_counter() - t0, 2),
            "p1_cpu_s": round(time.process_time() - c0, 2)}


def measure_costs(n: int, m: int, batch: int = 256, train_episodes: int = 400) -> dict[str, Any]:
    """Seconds per agent-step of ``SearchTrackSim.step`` (batch of ``batch`` episodes, random
    legal actions) and of the training kernel (``train_chunk``, CPU time), paper area."""
    from mav_sat.learning import qlearning
    from mav_sat.learning.engine import SearchTrackSim
    from mav_sat.learning.tiles import TileCoder

    sc = Config("cost", n, m).scenario()
    rng = np.random.default_rng(0)
    sim = SearchTrackSim(sc, reward="D")
    # environment step: whole episodes, random legal actions (action choice not timed)
    step_s, steps = 0.0, 0
    for rep in range(3):
        sim.reset(sample_episodes(sc, batch, 100 + rep))
        while not sim.done:
            legal = sim.legal_masks()
            u = rng.random(legal.shape) * legal
            acts = np.argmax(u, axis=-1)
            c0 = time.process_time()
            sim.step(acts)
            step_s += time.process_time() - c0
            steps += 1
    env_s = step_s / (steps * batch * n)
    # training step
    cc = TileCoderConfig()
    coder = TileCoder.build(cc)
    w = np.zeros((n, cc.n_rows, sc.n_actions), dtype=np.float32)

    def chunk(k: int, seed: int) -> float:
        traj = sample_episodes(sc, k, seed).trajectories(sc)
        rand = np.random.default_rng(seed).random((k, sc.horizon_steps, n, 2))
        f = np.empty(k)
        c0 = time.process_time()
        qlearning.train_chunk(w, traj, rand, 0, 0.2, 0.99997, 0.3, 0.99997, 0.9, True, sc.share_detections,
                              sc.detection_radius_m, sc.area_x_m, sc.area_y_m, sc.agent_start_m[0],
                              sc.agent_start_m[1], sc.action_deltas_m, 0.0, coder.inv_width,
                              coder.thresholds, coder.mult, coder.salt, cc.bits, f)
        return time.process_time() - c0

    chunk(2, 1)  # compile / load the cached kernel
    train_s = chunk(train_episodes, 2) / (train_episodes * sc.horizon_steps * n)
    return {"kind": "cost", "n": n, "m": m, "env_step_s_per_agent_step": env_s,
            "env_batch": batch, "train_step_s_per_agent_step": train_s, "train_episodes": train_episodes,
            "weights_bytes_per_agent": int(w[0].nbytes),
            "peak_rss_mb_worker": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def run_unit(unit: tuple) -> dict[str, Any]:
    kind, args = unit[0], unit[1:]
    if kind == "train":
        return train_and_score(*args)
    if kind == "p1":
        return solve_p1(*args)
    return measure_costs(*args)


def unit_key(rec: dict[str, Any]) -> str:
    if rec["kind"] == "train":
        return f"train/{rec['config']}/{rec['reward']}/{rec['seed']}"
    if rec["kind"] == "p1":
        return f"p1/{rec['config']}"
    return f"cost/{rec['n']}/{rec['m']}"


def units_for(configs: list[Config], cost_ns=COST_NS, cost_ms=COST_MS) -> list[tuple[str, tuple]]:
    """(key, unit) of every unit of work, the most expensive first."""
    out = []
    for c in configs:
        for reward in c.rewards:
            for s in c.seeds:
                out.append((f"train/{c.name}/{reward}/{s}", ("train", c, reward, s)))
        out.append((f"p1/{c.name}", ("p1", c)))
    out.sort(key=lambda ku: -(ku[1][1].n * ku[1][1].horizon * ku[1][1].episodes if ku[1][0] == "train"
                              else ku[1][1].n * ku[1][1].horizon * 1000))
    for n in cost_ns:
        for m in cost_ms:
            out.append((f"cost/{n}/{m}", ("cost", n, m)))
    return out


def load_records(path: Path) -> dict[str, dict[str, Any]]:
    recs: dict[str, dict[str, Any]] = {}
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                rec = json.loads(line)
                recs[unit_key(rec)] = rec
    return recs


def run_all(units: list[tuple[str, tuple]], path: Path, jobs: int) -> dict[str, dict[str, Any]]:
    """Run every unit not yet in ``path`` (JSON lines), appending each result as it finishes."""
    done = load_records(path)
    todo = [(k, u) for k, u in units if k not in done]
    print(f"{len(done)} units done, {len(todo)} to run on {jobs} processes", flush=True)
    path.parent.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=jobs) as pool, path.open("a") as fh:
        futs = {pool.submit(run_unit, u): k for k, u in todo}
        for fut in as_completed(futs):
            rec = fut.result()
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            done[futs[fut]] = rec
            print(f"done {futs[fut]}", flush=True)
    return done


def stay_baseline(cfg: Config) -> float:
    """Mean F when every agent stays at the start (the centre), on the evaluation episodes."""
    from mav_sat.learning.engine import SearchTrackSim

    sc = cfg.scenario()
    f = SearchTrackSim(sc).run(sample_episodes(sc, cfg.eval_episodes, EVAL_SEED),
                               lambda obs, legal: np.zeros(legal.shape[:2], dtype=np.int64))
    return float(f.mean())


# -- summary ------------------------------------------------------------------------------
def summarise(configs: list[Config], recs: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (configuration, reward): learned F (mean over seeds) against P1."""
    rows = []
    for c in configs:
        p1 = recs.get(f"p1/{c.name}")
        for reward in c.rewards:
            tr = [recs[f"train/{c.name}/{reward}/{s}"] for s in c.seeds if f"train/{c.name}/{reward}/{s}" in recs]
            if not tr or p1 is None:
                continue
            fs = [t["f_mean"] for t in tr]
            per_ep = np.array([t["per_episode_f"] for t in tr])  # (seeds, E)
            p1_ep = np.array(p1["per_episode_p1"])
            rows.append({
                "config": c.name, "n": c.n, "m": c.m, "area_m": c.area_m, "horizon": c.horizon,
                "entry": c.entry, "reward": reward, "episodes": c.episodes, "seeds": [t["seed"] for t in tr],
                "eval_episodes": p1["n_episodes"], "f_seeds": fs, "f_mean": float(np.mean(fs)),
                "f_std_seeds": float(np.std(fs)), "f_best": float(np.max(fs)),
                "p1_mean": p1["p1_mean"], "bound_mean": p1["bound_mean"], "gap_mean": p1["gap_mean"],
                "gap_max": p1["gap_max"], "n_optimal": p1["n_optimal"], "n_milp": p1["n_milp"],
                "p1_methods": p1["methods"], "time_limit_s": p1["time_limit_s"],
                "ratio": float(np.mean(fs) / p1["p1_mean"]),
                "max_f": c.m * c.horizon, "stay_f": stay_baseline(c),
                "p1_ge_f_all": bool(np.all(p1_ep[None] >= per_ep)),
                "train_wall_s": float(np.mean([t["train_wall_s"] for t in tr])),
                "train_cpu_s": float(np.mean([t["train_cpu_s"] for t in tr])),
                "p1_wall_s": p1["p1_wall_s"],
                "weights_bytes_per_agent": tr[0]["weights_bytes_per_agent"],
            })
    return rows


def plot_f(rows: list[dict[str, Any]], out: Path) -> None:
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
    ax.set_title(f"Learned F against P1, {rows[0]['eval_episodes']} evaluation episodes (seed {EVAL_SEED})")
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
    fig.savefig(out)
    plt.close(fig)


def plot_cost(costs: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4), dpi=110)
    for i, m in enumerate(sorted({c["m"] for c in costs})):
        cs = sorted((c for c in costs if c["m"] == m), key=lambda c: c["n"])
        ns = [c["n"] for c in cs]
        a1.plot(ns, [1e6 * c["env_step_s_per_agent_step"] for c in cs], "o-", color=f"C{i}", label=f"M = {m}")
        a2.plot(ns, [1e6 * c["train_step_s_per_agent_step"] for c in cs], "o-", color=f"C{i}", label=f"M = {m}")
    for a, t in ((a1, f"environment step (SearchTrackSim.step, batch {costs[0]['env_batch']})"),
                 (a2, "training step (compiled train_chunk)")):
        a.set_xscale("log", base=2)
        a.set_xticks(list(COST_NS))
        a.set_xticklabels([str(n) for n in COST_NS])
        a.set_xlabel("number of pursuers N")
        a.set_ylabel("CPU time per agent-step (µs)")
        a.set_title(t, fontsize=10)
        a.set_ylim(bottom=0)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)


def write_md(rows, costs, out: Path, meta: dict[str, Any]) -> None:
    L = ["# Scaling study (issue 7)", "",
         f"Command: `{meta['command']}` (commit {meta['commit']}). Study time: {meta['wall_s']:.0f} s wall, "
         f"{meta['cpu_s']:.0f} s CPU (the tool and its workers), on {meta['jobs']} worker processes of the 2-core "
         "development machine (other engineers' tests were running, load average about 3). Per-unit results: "
         f"`{meta['work']}/*.jsonl`.", "",
         "## Learned F against P1", "",
         "Method: the paper's method unchanged (tile coding, 64 tilings, 2^6 rows per tiling and agent, "
         "paper hyper-parameters), trained for the episodes shown, seeds as listed; each seed's greedy "
         f"team is scored on the same {rows[0]['eval_episodes'] if rows else '?'} evaluation episodes "
         f"(seed {EVAL_SEED}), and P1 is solved on those episodes with `solve_episodes(method=\"auto\")`: "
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
    out.write_text("\n".join(L))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--work", type=Path, default=Path("runs/scaling"))
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--note", action="append", default=[], help="a line for the notes section")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    units = units_for(CONFIGS)
    recs = run_all(units, args.work / "rows.jsonl", args.jobs)
    ru = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    # wall and CPU (this process and its workers) of the runs that did the work, summed over resumes
    timing = args.work / "timing.json"
    prev = json.loads(timing.read_text()) if timing.exists() else {"wall_s": 0.0, "cpu_s": 0.0}
    wall = prev["wall_s"] + time.perf_counter() - t0
    cpu = prev["cpu_s"] + sum(r.ru_utime + r.ru_stime for r in ru)
    timing.write_text(json.dumps({"wall_s": wall, "cpu_s": cpu}))
    rows = summarise(CONFIGS, recs)
    costs = [r for r in recs.values() if r["kind"] == "cost"]
    from mav_sat.learning.training import git_commit

    args.results.mkdir(parents=True, exist_ok=True)
    plot_f(rows, args.results / "scaling_f.png")
    plot_cost(costs, args.results / "scaling_cost.png")
    write_md(rows, costs, args.results / "scaling.md",
             {"command": "python tools/scaling.py " + " ".join(sys.argv[1:] if argv is None else argv),
              "commit": git_commit(), "wall_s": wall, "cpu_s": cpu, "jobs": args.jobs, "work": args.work,
              "notes": args.note})
    (args.work / "summary.json").write_text(json.dumps({"rows": rows, "costs": costs}, indent=1))
    print(json.dumps([{k: r[k] for k in ("config", "reward", "f_mean", "p1_mean", "ratio")} for r in rows]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
