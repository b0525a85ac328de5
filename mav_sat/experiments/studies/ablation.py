"""Ablation study of the learning core: what each change does to greedy F, over seeds.

Each variant is the paper's defaults with one change (:data:`VARIANTS`). For N in ``agents``
and each reward, ``seeds`` independent runs are trained (seeds 1000, 1001, ...) and every run's
greedy team is scored on the same :data:`EVAL_EPISODES` fixed evaluation episodes (seed
:data:`EVAL_SEED`). Each run is a task of the sweep engine (:mod:`mav_sat.experiments.harness.sweep`):
one atomic JSON result per run under the work directory, with the code version, so an
interrupted study resumes and a code change recomputes. ``python tools/ablation.py`` is its
command line. Never imports MAVLink code.

``python tools/ablation.py`` (:func:`main`):
Ablation study of the learning core: what each change does to greedy F, over seeds.

The command line of :mod:`mav_sat.experiments.studies.ablation`: each row trains ``--seeds``
independent runs of one variant (the paper's defaults with one change) for N in ``--agents``
with the rewards asked, scores every run's greedy team on the same 1000 evaluation episodes
(seed 12345) and prints mean ± std over runs as a Markdown table. Each run is a sweep task
under ``--work`` (resume; a code change recomputes).

    python tools/ablation.py --agents 2,4 --seeds 4 --work runs/ablation

``--beyond`` runs the issue-15 study instead: each change of
``mav_sat.experiments.studies.ablation.BEYOND_VARIANTS`` on the scaling configurations named by
``--configs`` (seeds 1..``--seeds``), with P1 on the same evaluation episodes, written as a
Markdown table to ``--out``; every run's policy is kept under ``--work``/policies:

    python tools/ablation.py --beyond --configs n4_m4 --seeds 2 --work runs/beyond --out results/beyond_ablation.md
"""

from __future__ import annotations

import argparse
import logging
import math
import re
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat._util.fileio import atomic_write_text
from mav_sat.errors import ExitCode
from mav_sat.experiments.harness.sweep import LocalBackend, Task, TaskOutput, default_workers, run_tasks
from mav_sat.experiments.harness.sweep.codeversion import code_version
from mav_sat.learning.rewards import REWARDS

if TYPE_CHECKING:  # types only: a task imports the scaling study when it runs
    from mav_sat.experiments.studies.scaling import Config as ScalingConfig

EVAL_SEED = 12345
EVAL_EPISODES = 1000
SEED_BASE = 1000

#: name -> (TrainConfig overrides, TileCoderConfig overrides, Scenario overrides)
VARIANTS: dict[str, tuple[dict[str, Any], dict[str, Any], dict[str, Any]]] = {
    "paper defaults, 2^6 rows per tiling": ({}, {}, {}),
    "table 2^4 rows per tiling": ({}, {"bits": 4}, {}),
    "table 2^5 rows per tiling": ({}, {"bits": 5}, {}),
    "table 2^8 rows per tiling": ({}, {"bits": 8}, {}),
    "table 2^14 rows (few collisions)": ({}, {"bits": 14}, {}),
    "step size 0.5 (0.5/64 per weight)": ({"alpha0": 0.5}, {}, {}),
    "no decay of alpha and epsilon": ({"alpha_decay": 1.0, "epsilon_decay": 1.0}, {}, {}),
    "optimistic init Q = 2": ({"q_init": 2.0}, {}, {}),
    "gamma 0.95": ({"gamma": 0.95}, {}, {}),
    "empty quadrant distance 70 m": ({"empty_distance_m": 70.0}, {}, {}),
    "own detections only (no sharing)": ({}, {}, {"share_detections": False}),
    "3e5 episodes, decays 0.99999": ({"episodes": 300_000, "alpha_decay": 0.99999, "epsilon_decay": 0.99999},
                                     {}, {}),
}


def run_task(payload: dict[str, Any]) -> TaskOutput:
    """Train one run of a variant and score its greedy team; CPU time of the training (s)."""
    from mav_sat.learning.episodes import sample_episodes
    from mav_sat.learning.scenario import Scenario
    from mav_sat.learning.tiles import TileCoderConfig
    from mav_sat.learning.training import TrainConfig, Trainer, evaluate_policy

    n, reward, seed = payload["agents"], payload["reward"], payload["seed"]
    scenario = Scenario(n_agents=n, **payload["scenario"])
    trainer = Trainer(scenario, TrainConfig(reward=reward, seed=seed, eval_every=10**9, **payload["train"]),
                      TileCoderConfig(**payload["coder"]))
    start_cpu_s = time.process_time()
    state = trainer.run()
    cpu_s = time.process_time() - start_cpu_s
    f = evaluate_policy(trainer.policy(state), sample_episodes(scenario, payload["eval_episodes"], EVAL_SEED))
    return TaskOutput(metrics={"variant": payload["variant"], "agents": n, "reward": reward, "seed": seed,
                               "mean_f": float(f.mean()), "cpu_s": round(cpu_s, 1)})


def slug(name: str) -> str:
    """A variant's name as a path component: ``"gamma 0.95"`` -> ``"gamma_0_95"``."""
    return re.sub(r"[^A-Za-z0-9]+", "_", name).strip("_")


def tasks_for(names: list[str], agents: list[int], rewards: list[str], seeds: int,
              eval_episodes: int = EVAL_EPISODES) -> list[Task]:
    """One task per (variant, N, reward, seed); key ``<variant slug>/N<n>_<reward>/seed<s>``.

    Raises:
        ValueError: an unknown variant name or reward, or fewer than one agent or seed.
    """
    unknown = [v for v in names if v not in VARIANTS]
    if unknown:
        raise ValueError(f"unknown ablation variant(s) {unknown}; known: {list(VARIANTS)}")
    if not rewards or any(r not in REWARDS for r in rewards):
        raise ValueError(f"rewards must be values of {REWARDS}, got {rewards!r}")
    if not agents or any(n < 1 for n in agents) or seeds < 1:
        raise ValueError(f"agents and seeds must be >= 1, got agents {agents!r}, seeds {seeds!r}")
    version = code_version(run_task)
    tasks = []
    for v in names:
        tr, tc, sc = VARIANTS[v]
        episodes = tr.get("episodes", 100_000)
        for n in agents:
            for r in rewards:
                for s in range(seeds):
                    payload = {"variant": v, "agents": n, "reward": r, "seed": SEED_BASE + s,
                               "train": tr, "coder": tc, "scenario": sc, "eval_episodes": eval_episodes}
                    tasks.append(Task(f"{slug(v)}/N{n}_{r}/seed{SEED_BASE + s}", run_task, payload,
                                      float(episodes * n), version))
    return tasks


def run_ablation(tasks: list[Task], work: Path, workers: int, progress: bool = True) -> list[dict[str, Any]]:
    """Run the unfinished tasks on ``workers`` local processes; every finished run's metrics.

    Raises:
        RuntimeError: some task failed every attempt (the finished ones stay stored).
    """
    report = run_tasks(tasks, work, LocalBackend(workers), progress=progress, desc="ablation")
    if report.failed:
        raise RuntimeError(f"{len(report.failed)} ablation task(s) failed; see {work / 'failed.json'}; "
                           "run again to retry them")
    return [report.results[t.key]["metrics"] for t in tasks]


def table_markdown(rows: list[dict[str, Any]], names: list[str], agents: list[int], rewards: list[str]) -> str:
    """Mean ± std over seeds (ddof = 0) of each run's mean greedy F, one line per variant, N, reward."""
    lines = ["| change | N | reward | F (mean ± std over seeds) | seeds |", "|---|---|---|---|---|"]
    for v in names:
        for n in agents:
            for r in rewards:
                f = [x["mean_f"] for x in rows if (x["variant"], x["agents"], x["reward"]) == (v, n, r)]
                if f:
                    lines.append(f"| {v} | {n} | {r} | {np.mean(f):.2f} ± {np.std(f):.2f} | {len(f)} |")
    return "\n".join(lines) + "\n"


# -- beyond the paper: each change on the larger configurations, against P1 ---------------------
_LN10 = math.log(10.0)
#: The method name of the hand-written reference rows (``mav_sat.learning.heuristic``).
HEURISTIC = "heuristic"
#: Training overrides that are ``mav_sat.learning.guided.guided_run``'s, not TrainConfig's.
GUIDE_KEYS = ("demo_fraction", "demo_until", "demo_particles")


def _decay_to(e_folds: float, episodes: int) -> float:
    """The per-episode decay that shrinks a schedule by ``exp(-e_folds)`` over ``episodes``
    (the paper's 0.99997 over 100,000 episodes is about 3 e-folds)."""
    return math.exp(-e_folds / episodes)


#: name -> (TrainConfig overrides, TileCoderConfig overrides, method); the method's recipe
#: (``mav_sat.learning.methods.configs_for``) is built first, the overrides go on top of it.
BEYOND_VARIANTS: dict[str, tuple[dict[str, Any], dict[str, Any], str]] = {
    "paper (100,000 episodes)": ({}, {}, "paper"),
    "paper, 2^10 rows per tiling": ({}, {"bits": 10}, "paper"),
    "paper, empty quadrant distance 70 m": ({"empty_distance_m": 70.0}, {}, "paper"),
    "paper, gamma 0.97": ({"gamma": 0.97}, {}, "paper"),
    "paper, 300,000 episodes, decays stretched": ({"episodes": 300_000, "alpha_decay": 0.99999,
                                                   "epsilon_decay": 0.99999}, {}, "paper"),
    "paper + shaping 0.05 / m": ({"shaping_per_m": 0.05}, {}, "paper"),
    "paper + shaping 0.2 / m": ({"shaping_per_m": 0.2}, {}, "paper"),
    "paper + shaping 0.05 / m, 300,000 episodes": ({"shaping_per_m": 0.05, "episodes": 300_000,
                                                   "alpha_decay": 0.99999, "epsilon_decay": 0.99999},
                                                  {}, "paper"),
    "paper, length tiles 50 m": ({}, {"length_width_m": 50.0}, "paper"),
    "scaled (tile widths with the area, shaping 0.05 / m)": ({}, {}, "scaled"),
    "scaled, shaping 0.1 / m": ({"shaping_per_m": 0.1}, {}, "scaled"),
    "scaled, 2^8 rows per tiling": ({}, {"bits": 8}, "scaled"),
    # the paper+step feature set (a 19th state number, the step index; tile width in steps)
    "scaled + step feature, width 10 steps": ({}, {"step_width": 10.0}, "scaled"),
    "scaled + step feature, width 5 steps": ({}, {"step_width": 5.0}, "scaled"),
    "scaled + step feature, width 30 steps": ({}, {"step_width": 30.0}, "scaled"),
    "scaled, epsilon0 0.5": ({"epsilon0": 0.5}, {}, "scaled"),
    "scaled, optimistic Q init 5": ({"q_init": 5.0}, {}, "scaled"),
    "scaled + step feature, width 10 steps, 300,000 episodes": ({"episodes": 300_000}, {"step_width": 10.0}, "scaled"),
    "scaled + step feature, width 10 steps, 2^8 rows per tiling": ({}, {"step_width": 10.0, "bits": 8}, "scaled"),
    # budget scaling (N4 M4): decays stretched so they end where the paper's end ...
    "scaled, 300,000 episodes": ({"episodes": 300_000}, {}, "scaled"),
    "scaled, 1,000,000 episodes": ({"episodes": 1_000_000}, {}, "scaled"),
    "scaled, 3,000,000 episodes": ({"episodes": 3_000_000}, {}, "scaled"),
    "scaled without shaping, 1,000,000 episodes": ({"episodes": 1_000_000, "shaping_per_m": 0.0}, {}, "scaled"),
    "scaled without shaping, 3,000,000 episodes": ({"episodes": 3_000_000, "shaping_per_m": 0.0}, {}, "scaled"),
    # ... or with the step size ending 10x lower (alpha_T = 0.2 e^-3 / 10; epsilon as above)
    "scaled, 1,000,000 episodes, alpha ends 10x lower": (
        {"episodes": 1_000_000, "alpha_decay": _decay_to(3 + _LN10, 1_000_000)}, {}, "scaled"),
    "scaled, 3,000,000 episodes, alpha ends 10x lower": (
        {"episodes": 3_000_000, "alpha_decay": _decay_to(3 + _LN10, 3_000_000)}, {}, "scaled"),
    # not learned: the hand-written reference team with the same sensing (its "train CPU" is the
    # CPU of flying the evaluation episodes); the overrides are heuristic_scores' arguments
    "reference heuristic (hand-written, not learned)": ({}, {}, HEURISTIC),
    "reference heuristic with a rollout of its search rule (not learned)": ({"n_particles": 200, "rollout": True},
                                                                            {}, HEURISTIC),
    # guided exploration: a share of the training episodes flown by the reference team (off-policy)
    "scaled, 30 % of episodes flown by the reference team": ({"demo_fraction": 0.3, "demo_until": 10**9},
                                                              {}, "scaled"),
    "scaled, the first 20,000 episodes flown by the reference team": ({"demo_fraction": 1.0,
                                                                       "demo_until": 20_000}, {}, "scaled"),
    "scaled, 10 % of episodes flown by the reference team": ({"demo_fraction": 0.1, "demo_until": 10**9},
                                                              {}, "scaled"),
    "scaled, 5 % of episodes flown by the reference team": ({"demo_fraction": 0.05, "demo_until": 10**9},
                                                             {}, "scaled"),
    "scaled, 20 % of episodes flown by the reference team": ({"demo_fraction": 0.2, "demo_until": 10**9},
                                                              {}, "scaled"),
    "scaled, 10 % flown by the reference team, 2^8 rows per tiling": ({"demo_fraction": 0.1, "demo_until": 10**9},
                                                                      {"bits": 8}, "scaled"),
    "scaled, 10 % flown by the reference team in the first 50,000 episodes": ({"demo_fraction": 0.1,
                                                                               "demo_until": 50_000}, {}, "scaled"),
    # capacity with a larger budget
    "scaled, 1,000,000 episodes, 2^10 rows per tiling, length tiles 12.5 m": ({"episodes": 1_000_000},
                                                                             {"bits": 10, "length_width_m": 12.5},
                                                                             "scaled"),
    "scaled, 1,000,000 episodes, 2^8 rows per tiling": ({"episodes": 1_000_000}, {"bits": 8}, "scaled"),
    "scaled, 1,000,000 episodes, 10 % flown by the reference team in the first 200,000": (
        {"episodes": 1_000_000, "demo_fraction": 0.1, "demo_until": 200_000}, {}, "scaled"),
    "scaled, 3,000,000 episodes, 2^8 rows per tiling": ({"episodes": 3_000_000}, {"bits": 8}, "scaled"),
    "scaled, 1,000,000 episodes, 2^10 rows per tiling": ({"episodes": 1_000_000}, {"bits": 10}, "scaled"),
    "scaled, 1,000,000 episodes, 2^8 rows per tiling, alpha ends 10x lower": (
        {"episodes": 1_000_000, "alpha_decay": _decay_to(3 + _LN10, 1_000_000)}, {"bits": 8}, "scaled"),
}


def beyond_task(payload: dict[str, Any]) -> TaskOutput:
    """Train one seed of a beyond variant on a scaling configuration; greedy F on the
    configuration's evaluation episodes (seed :data:`mav_sat.experiments.studies.scaling.EVAL_SEED`)."""
    import dataclasses

    from mav_sat.experiments.studies.scaling import EVAL_SEED as SCALING_EVAL_SEED
    from mav_sat.experiments.studies.scaling import Config
    from mav_sat.learning.episodes import sample_episodes
    from mav_sat.learning.methods import configs_for
    from mav_sat.learning.training import Trainer, evaluate_policy
    from mav_sat.policy import save_policy

    cfg = Config.from_dict(payload["config"])
    sc = cfg.scenario()
    tr, tc, method = payload["train"], payload["coder"], payload["method"]
    if method == HEURISTIC:
        return _heuristic_task(payload, cfg)
    guide = {k: tr[k] for k in GUIDE_KEYS if k in tr}
    train_cfg, coder = configs_for(method, sc, seed=payload["seed"], eval_every=10**9, eval_episodes=20,
                                   **{k: v for k, v in tr.items() if k not in GUIDE_KEYS})
    trainer = Trainer(sc, train_cfg, dataclasses.replace(coder, **tc))
    start_cpu_s, start_wall_s = time.process_time(), time.perf_counter()
    if guide:  # demonstrations by the hand-written team (mav_sat.learning.guided)
        from mav_sat.learning.guided import guided_run

        state = guided_run(trainer, **guide)
    else:
        state = trainer.run()
    cpu_s, elapsed_wall_s = time.process_time() - start_cpu_s, time.perf_counter() - start_wall_s
    policy = trainer.policy(state)
    f = evaluate_policy(policy, sample_episodes(sc, cfg.eval_episodes, SCALING_EVAL_SEED))
    if payload.get("policy_out"):
        policy.evaluation = {"mean_f": float(f.mean()), "std_f": float(f.std()), "n_episodes": int(f.size),
                             "episodes_seed": SCALING_EVAL_SEED}
        save_policy(policy, Path(payload["policy_out"]))
    return TaskOutput(metrics={"variant": payload["variant"], "config": cfg.name, "seed": payload["seed"],
                               "mean_f": float(f.mean()), "cpu_s": round(cpu_s, 1), "wall_s": round(elapsed_wall_s, 1),
                               "episodes": train_cfg.episodes, "policy": payload.get("policy_out")})


def _heuristic_task(payload: dict[str, Any], cfg: ScalingConfig) -> TaskOutput:
    """The hand-written reference team (``mav_sat.learning.heuristic``, not learned) on the
    configuration's evaluation episodes; the seed draws its belief's particles."""
    from mav_sat.experiments.studies.scaling import EVAL_SEED as SCALING_EVAL_SEED
    from mav_sat.learning.episodes import sample_episodes
    from mav_sat.learning.heuristic import heuristic_scores

    sc = cfg.scenario()
    start_cpu_s, start_wall_s = time.process_time(), time.perf_counter()
    f, first = heuristic_scores(sc, sample_episodes(sc, cfg.eval_episodes, SCALING_EVAL_SEED),
                                seed=payload["seed"], **payload["train"])
    cpu_s, elapsed_wall_s = time.process_time() - start_cpu_s, time.perf_counter() - start_wall_s
    return TaskOutput(metrics={"variant": payload["variant"], "config": cfg.name, "seed": payload["seed"],
                               "mean_f": float(f.mean()), "cpu_s": round(cpu_s, 1), "wall_s": round(elapsed_wall_s, 1),
                               "episodes": 0, "policy": None,
                               "first_detection_mean": float(first.mean()),
                               "never_detected": float((first > sc.horizon_steps).mean())})


def beyond_tasks(names: list[str], configs: list[str], seeds: list[int],
                 policy_dir: Path | None = None) -> list[Task]:
    """One task per (variant, configuration of ``mav_sat.experiments.studies.scaling.CONFIGS``, seed);
    key ``beyond/<variant slug>/<config>/seed<s>``, plus one P1 task per configuration. With
    ``policy_dir`` each run also writes its policy to ``policy_dir/<variant slug>/<config>_seed<s>.npz``.

    Raises:
        ValueError: an unknown variant or configuration name, or no seed.
    """
    from mav_sat.experiments.studies.scaling import CONFIGS, p1_task

    by_name = {c.name: c for c in CONFIGS}
    unknown = [v for v in names if v not in BEYOND_VARIANTS] + [c for c in configs if c not in by_name]
    if unknown or not seeds:
        raise ValueError(f"unknown variant(s) or configuration(s) {unknown} (or no seeds); variants: "
                         f"{list(BEYOND_VARIANTS)}; configurations: {list(by_name)}")
    from mav_sat.experiments.harness.sweep.codeversion import source_hash
    from mav_sat.learning import guided, heuristic

    # beyond_task's results also depend on the reference team and the guided driver
    helpers = source_hash([Path(heuristic.__file__), Path(guided.__file__)])
    version = f"{code_version(beyond_task)}; experiments {helpers}"
    tasks = [Task(f"beyond/p1/{c}", p1_task, {"config": by_name[c].to_dict(), "eval_episodes":
                                               by_name[c].eval_episodes}, 1.0, code_version(p1_task))
             for c in configs]
    for v in names:
        tr, tc, method = BEYOND_VARIANTS[v]
        for c in configs:
            cfg = by_name[c]
            for s in seeds:
                payload = {"variant": v, "config": cfg.to_dict(), "seed": s, "train": tr, "coder": tc,
                           "method": method,
                           "policy_out": str(policy_dir / slug(v) / f"{c}_seed{s}.npz") if policy_dir else None}
                tasks.append(Task(f"beyond/{slug(v)}/{c}/seed{s}", beyond_task, payload,
                                  float(cfg.n * cfg.horizon), version))
    return tasks


def beyond_table(results: list[dict[str, Any]], names: list[str], configs: list[str]) -> str:
    """F (mean ± std over seeds, min seed), F / P1 and the seeds, one line per variant and
    configuration; ``results`` are the metrics of :func:`beyond_tasks`' tasks."""
    p1 = {r["config"]: r["p1_mean"] for r in results if r.get("kind") == "p1"}
    lines = ["| change | configuration | F (mean ± std over seeds) | min seed / mean | P1 | F / P1 | seeds | "
             "train CPU s per seed |", "|---|---|---|---|---|---|---|---|"]
    for v in names:
        for c in configs:
            rs = [r for r in results if r.get("variant") == v and r.get("config") == c]
            if not rs:
                continue
            f = np.array([r["mean_f"] for r in rs])
            cpu = np.mean([r["cpu_s"] for r in rs])
            lines.append(f"| {v} | {c} | {f.mean():.2f} ± {f.std():.2f} | {f.min() / f.mean():.3f} | "
                         f"{p1[c]:.2f} | {100 * f.mean() / p1[c]:.1f} % | {len(f)} | {cpu:.0f} |")
    return "\n".join(lines) + "\n"


#: The first line of ``python tools/...``'s help.
CLI_DESCRIPTION = 'Ablation study of the learning core: what each change does to greedy F, over seeds.'


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=CLI_DESCRIPTION, formatter_class=HelpFormatter)
    ap.add_argument("--agents", default="2,4", help="comma-separated team sizes N")
    ap.add_argument("--rewards", default="D", help="comma-separated rewards: D (difference), G (global)")
    ap.add_argument("--seeds", type=int, default=4, help="runs per variant, N and reward")
    ap.add_argument("--variants", default="all", help="comma-separated variant numbers (1-based) or 'all'")
    ap.add_argument("--workers", type=int, default=default_workers(), help="worker processes (default: the cores)")
    ap.add_argument("--work", type=Path, default=Path("runs/ablation"), help="task results (resume from here)")
    ap.add_argument("--beyond", action="store_true",
                    help="the study beyond the paper (the BEYOND_VARIANTS, scored against P1)")
    ap.add_argument("--configs", default="n4_m4",
                    help="with --beyond: comma-separated scaling configurations (n4_m4, n8_m4, ...)")
    ap.add_argument("--out", type=Path, default=None, help="with --beyond: also write the table to this file")
    args = ap.parse_args(argv)
    if args.beyond:
        return _beyond(ap, args)
    names = list(VARIANTS)
    try:
        agents = [int(n) for n in args.agents.split(",")]
        if args.variants != "all":
            idx = [int(i) for i in args.variants.split(",")]
            if any(not 1 <= i <= len(names) for i in idx):
                raise ValueError(f"variant numbers are 1..{len(names)}")
            names = [names[i - 1] for i in idx]
    except ValueError as exc:
        ap.error(f"bad --agents or --variants: {exc}")
    rewards = args.rewards.split(",")
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        tasks = tasks_for(names, agents, rewards, args.seeds)
    except ValueError as exc:
        ap.error(str(exc))
    rows = run_ablation(tasks, args.work, args.workers)
    print("\n" + table_markdown(rows, names, agents, rewards), end="")
    return 0


def _beyond(ap: argparse.ArgumentParser, args: argparse.Namespace) -> int:
    names = list(BEYOND_VARIANTS)
    if args.variants != "all":
        try:
            names = [names[int(i) - 1] for i in args.variants.split(",")]
        except (ValueError, IndexError):
            ap.error(f"--variants: numbers 1..{len(names)} or 'all'")
    configs = args.configs.split(",")
    try:
        tasks = beyond_tasks(names, configs, list(range(1, args.seeds + 1)), policy_dir=args.work / "policies")
    except ValueError as exc:
        ap.error(str(exc))
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    report = run_tasks(tasks, args.work, LocalBackend(args.workers), progress=True, desc="beyond")
    if report.failed:
        print(f"{len(report.failed)} task(s) failed; see {args.work / 'failed.json'}; run again to retry")
        return int(ExitCode.INCOMPLETE)
    table = beyond_table([report.results[t.key]["metrics"] for t in tasks], names, configs)
    if args.out is not None:
        atomic_write_text(args.out, table)
    print("\n" + table, end="")
    return 0
