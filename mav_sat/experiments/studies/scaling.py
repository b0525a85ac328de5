"""Scaling study: learned F against P1, step costs and memory as N and M grow.

For each configuration of :data:`CONFIGS` this trains the paper's method (tile-coded
independent Q-learning) for a few seeds, scores every seed's greedy team on fixed evaluation
episodes (seed :data:`EVAL_SEED`) and solves P1 on the same episodes
(``mav_sat.optimal.solve_episodes``, method "auto": the DP where it is certified, else the MILP
with a per-episode time limit and its reported gap). It also times one environment step
(``SearchTrackSim.step`` on a batch) and one training step (the compiled ``train_chunk``) per
agent-step for N in :data:`COST_NS` and M in :data:`COST_MS`, and records the weight memory per
agent.

Every unit of work is a task of the sweep engine (:mod:`mav_sat.experiments.harness.sweep.engine`):
its result is one atomically written JSON file under the work directory, carrying the code
version, so a killed study resumes where it stopped and a study rerun after a code change
recomputes what that code computes. :func:`study` runs it and writes ``scaling.md`` and the
figures (:mod:`mav_sat.experiments.studies.scaling_report`); ``python tools/scaling.py`` is its
command line. Never imports MAVLink code.

``python tools/scaling.py`` (:func:`main`):
Scaling study: learned F against P1, step costs and memory as N and M grow.

The command line of :func:`mav_sat.experiments.studies.scaling.study`: every unit of work is a task of
the sweep engine under ``--work`` (one atomic JSON file each, with the code version), so a
killed study resumes and a code change recomputes; at the end it writes
``results/scaling.md`` and ``results/scaling_*.png``. Like every benchmark it refuses a source
tree with uncommitted changes unless ``--allow-dirty`` (then the report's commit ends ``+dirty``).

    python tools/scaling.py --jobs 2
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import os
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat._util.fileio import atomic_write_text
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.sweep import LocalBackend, Task, TaskOutput, default_workers, run_tasks
from mav_sat.experiments.harness.sweep.codeversion import code_version
from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.scenario import Scenario, TargetEntry
from mav_sat.learning.tiles import TileCoderConfig

log = logging.getLogger(__name__)
EVAL_SEED = 12345


@dataclass(frozen=True)
class Config:
    """One row of the F-against-P1 table.

    Attributes:
        name: Row name, part of the task keys.
        n: Pursuers N.
        m: Targets M (entering from all four sides when M > 2, west/east otherwise).
        rewards: Rewards trained ("D", "G").
        area_m: Side of the square area (m).
        horizon: Episode length T (steps).
        episodes: Training episodes per seed.
        seeds: Training seeds.
        eval_episodes: Evaluation episodes (seed :data:`EVAL_SEED`), for the team and P1.
        time_limit_s: MILP time limit per episode (s), where P1 needs the MILP.
        extra: Further :class:`~mav_sat.learning.scenario.Scenario` fields.
    """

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
    def entry(self) -> TargetEntry:
        return "all_sides" if self.m > 2 else "west_east"

    def scenario(self) -> Scenario:
        half = self.area_m / 2.0
        return Scenario(n_agents=self.n, n_targets=self.m, area_x_m=self.area_m, area_y_m=self.area_m,
                        agent_start_m=(half, half), horizon_steps=self.horizon, target_entry=self.entry,
                        **self.extra)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Config:
        return cls(**{**d, "rewards": tuple(d["rewards"]), "seeds": tuple(d["seeds"])})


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
COST_NS = (2, 4, 8, 16)
COST_MS = (2, 4, 8)


# -- what the workers run ------------------------------------------------------------------
def train_task(payload: dict[str, Any]) -> TaskOutput:
    """Train one seed of ``payload["config"]`` with ``payload["reward"]``; greedy F on the
    evaluation episodes (``payload["eval_episodes"]``), train wall and CPU time (s)."""
    from mav_sat.learning.training import TrainConfig, Trainer, evaluate_policy

    cfg = Config.from_dict(payload["config"])
    reward, seed, n_eval = payload["reward"], payload["seed"], payload["eval_episodes"]
    sc = cfg.scenario()
    tc = TrainConfig(reward=reward, episodes=cfg.episodes, seed=seed, eval_every=cfg.episodes,
                     eval_episodes=50, chunk_episodes=min(1000, cfg.episodes))
    start_wall_s, start_cpu_s = time.perf_counter(), time.process_time()
    trainer = Trainer(sc, tc, TileCoderConfig())
    st = trainer.run()
    elapsed_wall_s, cpu = time.perf_counter() - start_wall_s, time.process_time() - start_cpu_s
    pol = trainer.policy(st)
    f = evaluate_policy(pol, sample_episodes(sc, n_eval, EVAL_SEED))
    return TaskOutput(metrics={
        "kind": "train", "config": cfg.name, "reward": reward, "seed": seed, "episodes": cfg.episodes,
        "f_mean": float(f.mean()), "f_std": float(f.std()), "per_episode_f": f.astype(int).tolist(),
        "train_wall_s": round(elapsed_wall_s, 2), "train_cpu_s": round(cpu, 2),
        "weights_bytes_per_agent": int(st.weights[0].nbytes)})


def p1_task(payload: dict[str, Any]) -> TaskOutput:
    """P1 of ``payload["config"]`` on the evaluation episodes (DP where certified, else MILP)."""
    from mav_sat.optimal import solve_episodes

    cfg = Config.from_dict(payload["config"])
    sc = cfg.scenario()
    ep = sample_episodes(sc, payload["eval_episodes"], EVAL_SEED)
    start_wall_s, start_cpu_s = time.perf_counter(), time.process_time()
    r = solve_episodes(sc, ep, method="auto", time_limit_s=cfg.time_limit_s, threads=1)
    methods = sorted(set(r.method))
    return TaskOutput(metrics={
        "kind": "p1", "config": cfg.name, "p1_mean": r.mean_f, "p1_std": r.std_f,
        "per_episode_p1": r.per_episode_f.astype(int).tolist(), "bound_mean": float(r.bound.mean()),
        "gap_mean": float(r.gap.mean()), "gap_max": float(r.gap.max()),
        "n_optimal": sum(s == "optimal" for s in r.status), "n_episodes": len(ep),
        "n_milp": sum(mm == "milp" for mm in r.method), "methods": methods,
        "time_limit_s": cfg.time_limit_s, "p1_wall_s": round(time.perf_counter() - start_wall_s, 2),
        "p1_cpu_s": round(time.process_time() - start_cpu_s, 2)})


def cost_task(payload: dict[str, Any]) -> TaskOutput:
    """CPU seconds per agent-step of ``SearchTrackSim.step`` (a batch of ``batch`` episodes,
    random legal actions) and of the training kernel (``train_chunk``), paper area."""
    from mav_sat.learning import qlearning
    from mav_sat.learning.engine import SearchTrackSim
    from mav_sat.learning.kernel_args import kernel_args
    from mav_sat.learning.tiles import TileCoder
    from mav_sat.learning.training import TrainConfig

    n, m, batch, train_episodes = payload["n"], payload["m"], payload["batch"], payload["train_episodes"]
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
    kargs = kernel_args(sc, coder, TrainConfig(reward="D"))  # the paper's hyper-parameters

    def chunk(k: int, seed: int) -> float:
        traj = sample_episodes(sc, k, seed).trajectories(sc)
        rand = np.random.default_rng(seed).random((k, sc.horizon_steps, n, 2))
        f = np.empty(k)
        c0 = time.process_time()
        qlearning.train_chunk(w, traj, rand, 0, *kargs.train, f)
        return time.process_time() - c0

    chunk(2, 1)  # compile / load the cached kernel
    train_s = chunk(train_episodes, 2) / (train_episodes * sc.horizon_steps * n)
    return TaskOutput(metrics={
        "kind": "cost", "n": n, "m": m, "env_step_s_per_agent_step": env_s,
        "env_batch": batch, "train_step_s_per_agent_step": train_s, "train_episodes": train_episodes,
        "weights_bytes_per_agent": int(w[0].nbytes),
        "peak_rss_mb_worker": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024})


# -- the tasks --------------------------------------------------------------------------------
def tasks_for(configs: list[Config], cost_ns: tuple[int, ...] = COST_NS, cost_ms: tuple[int, ...] = COST_MS,
              batch: int = 256, train_episodes: int = 400) -> list[Task]:
    """Every task of the study: keys ``train/<config>/<reward>/<seed>``, ``p1/<config>`` and
    ``cost/<n>/<m>``; cost is the expected agent-steps, so the largest are submitted first."""
    tasks = []
    for c in configs:
        cfg = c.to_dict()
        for reward in c.rewards:
            for s in c.seeds:
                tasks.append(Task(f"train/{c.name}/{reward}/{s}", train_task,
                                  {"kind": "train", "config": cfg, "reward": reward, "seed": s,
                                   "eval_episodes": c.eval_episodes},
                                  float(c.n * c.horizon * c.episodes), code_version(train_task)))
        tasks.append(Task(f"p1/{c.name}", p1_task, {"kind": "p1", "config": cfg, "eval_episodes": c.eval_episodes},
                          float(c.n * c.horizon * 1000), code_version(p1_task)))
    for n in cost_ns:
        for m in cost_ms:
            tasks.append(Task(f"cost/{n}/{m}", cost_task,
                              {"kind": "cost", "n": n, "m": m, "batch": batch, "train_episodes": train_episodes},
                              0.0, code_version(cost_task)))
    return tasks


def run_study(tasks: list[Task], work: Path, jobs: int, progress: bool = True) -> dict[str, dict[str, Any]]:
    """Run every task not yet finished under ``work`` on ``jobs`` local processes.

    Returns:
        Each task's metrics, by key.

    Raises:
        RuntimeError: some task failed every attempt (the finished ones stay stored).
    """
    report = run_tasks(tasks, work, LocalBackend(jobs), progress=progress, desc="scaling")
    if report.failed:
        raise RuntimeError(f"{len(report.failed)} scaling task(s) failed ({', '.join(sorted(report.failed))}); "
                           f"see {work / 'failed.json'}; run again to retry them")
    log.info("scaling: %d tasks run, %d resumed", len(report.ran), len(report.skipped))
    return {k: r["metrics"] for k, r in report.results.items()}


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


def study(configs: list[Config], work: Path, results: Path, jobs: int, command: str,
          notes: list[str] | None = None, progress: bool = True, commit: str | None = None) -> dict[str, Any]:
    """Run (or resume) the study and write ``results/scaling.md``, ``scaling_f.png``,
    ``scaling_cost.png`` and ``work/summary.json``; returns the summary. ``commit``: what the
    report names as the code's commit (default: :func:`~mav_sat.learning.training.git_commit`).

    Wall and CPU time (s, this process and its workers) are summed over the calls that did the
    work (``work/timing.json``), so a resumed study reports the time of all its parts.
    """
    from mav_sat.experiments.studies import scaling_report
    from mav_sat.learning.training import git_commit

    start_wall_s = time.perf_counter()
    load0 = os.getloadavg()
    commit = git_commit() if commit is None else commit
    recs = run_study(tasks_for(configs), work, jobs, progress=progress)
    ru = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
    timing = work / "timing.json"
    prev = json.loads(timing.read_text()) if timing.exists() else {"wall_s": 0.0, "cpu_s": 0.0}
    elapsed_wall_s = prev["wall_s"] + time.perf_counter() - start_wall_s
    cpu = prev["cpu_s"] + sum(r.ru_utime + r.ru_stime for r in ru)
    atomic_write_text(timing, json.dumps({"wall_s": elapsed_wall_s, "cpu_s": cpu}) + "\n")
    rows = summarise(configs, recs)
    costs = [r for r in recs.values() if r["kind"] == "cost"]
    results.mkdir(parents=True, exist_ok=True)
    scaling_report.plot_f(rows, results / "scaling_f.png", EVAL_SEED)
    scaling_report.plot_cost(costs, results / "scaling_cost.png")
    meta = {"command": command, "commit": commit, "eval_seed": EVAL_SEED, "wall_s": elapsed_wall_s, "cpu_s": cpu,
            "jobs": jobs, "work": work,
            "notes": list(notes or []), "load_avg_1min_start": load0[0],
            "load_avg_1min_end": os.getloadavg()[0], "cores": os.cpu_count()}
    scaling_report.write_md(rows, costs, results / "scaling.md", meta)
    summary = {"rows": rows, "costs": costs, "commit": commit, "command": command}
    atomic_write_text(work / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary


#: The first line of ``python tools/...``'s help.
CLI_DESCRIPTION = 'Scaling study: learned F against P1, step costs and memory as N and M grow.'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=CLI_DESCRIPTION, formatter_class=HelpFormatter)
    ap.add_argument("--jobs", type=int, default=default_workers(), help="worker processes (default: the cores)")
    ap.add_argument("--work", type=Path, default=Path("runs/scaling"), help="task results (resume from here)")
    ap.add_argument("--results", type=Path, default=Path("results"), help="where scaling.md and the figures go")
    ap.add_argument("--note", action="append", default=[], help="a line for the notes section (repeatable)")
    ap.add_argument("--allow-dirty", action="store_true",
                    help="run on a tree with uncommitted changes; the report's commit says +dirty")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error(f"--jobs must be >= 1, got {args.jobs}")
    tree = provenance.start_cli("scaling", args, argv).tree
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    command = "python tools/scaling.py " + " ".join(sys.argv[1:] if argv is None else argv)
    summary = study(CONFIGS, args.work, args.results, args.jobs, command.strip(), notes=args.note,
                    commit=tree.commit + ("+dirty" if tree.dirty else ""))
    print(json.dumps([{k: r[k] for k in ("config", "reward", "f_mean", "p1_mean", "ratio")}
                      for r in summary["rows"]]))
    return 0
