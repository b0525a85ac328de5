"""Ablation study of the learning core: what each change does to greedy F, over seeds.

Each variant is the paper's defaults with one change (:data:`VARIANTS`). For N in ``agents``
and each reward, ``seeds`` independent runs are trained (seeds 1000, 1001, ...) and every run's
greedy team is scored on the same :data:`EVAL_EPISODES` fixed evaluation episodes (seed
:data:`EVAL_SEED`). Each run is a task of the sweep engine (:mod:`mav_sat.experiments.sweep`):
one atomic JSON result per run under the work directory, with the code version, so an
interrupted study resumes and a code change recomputes. ``python tools/ablation.py`` is its
command line. Never imports MAVLink code.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat.experiments.sweep import LocalBackend, Task, TaskOutput, run_tasks
from mav_sat.experiments.sweep.codeversion import code_version
from mav_sat.learning.rewards import REWARDS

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
    t0 = time.process_time()
    state = trainer.run()
    cpu = time.process_time() - t0
    f = evaluate_policy(trainer.policy(state), sample_episodes(scenario, payload["eval_episodes"], EVAL_SEED))
    return TaskOutput(metrics={"variant": payload["variant"], "agents": n, "reward": reward, "seed": seed,
                               "mean_f": float(f.mean()), "cpu_s": round(cpu, 1)})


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
