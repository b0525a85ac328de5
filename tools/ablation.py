"""Ablation study of the learning core: what each change does to greedy F, over seeds.

Each row trains ``--seeds`` independent runs of one configuration (the paper's defaults with
one change) for N in ``--agents`` with reward D (and G where asked), scores every run's
greedy team on the same 1000 fixed evaluation episodes (seed 12345) and prints mean ± std
over runs as a Markdown table (also written to ``--out`` as JSON lines, one per run, so an
interrupted study resumes where it stopped).

    python tools/ablation.py --agents 2,4 --seeds 4 --out runs/ablation.jsonl
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import numpy as np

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


def run_one(name: str, n: int, reward: str, seed: int) -> dict[str, Any]:
    from mav_sat.learning.episodes import sample_episodes
    from mav_sat.learning.scenario import Scenario
    from mav_sat.learning.tiles import TileCoderConfig
    from mav_sat.learning.training import TrainConfig, Trainer, evaluate_policy

    tr, tc, sc = VARIANTS[name]
    scenario = Scenario(n_agents=n, **sc)
    trainer = Trainer(scenario, TrainConfig(reward=reward, seed=seed, eval_every=10**9, **tr),
                      TileCoderConfig(**tc))
    t0 = time.process_time()
    state = trainer.run()
    cpu = time.process_time() - t0
    f = evaluate_policy(trainer.policy(state), sample_episodes(scenario, 1000, 12345))
    return {"variant": name, "agents": n, "reward": reward, "seed": seed, "mean_f": float(f.mean()),
            "cpu_s": round(cpu, 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agents", default="2,4")
    ap.add_argument("--rewards", default="D")
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--variants", default="all", help="comma-separated variant numbers (1-based) or 'all'")
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, default=Path("runs/ablation.jsonl"))
    args = ap.parse_args()
    names = list(VARIANTS)
    if args.variants != "all":
        names = [names[int(i) - 1] for i in args.variants.split(",")]
    done: list[dict[str, Any]] = []
    if args.out.exists():
        done = [json.loads(line) for line in args.out.read_text().splitlines() if line.strip()]
    have = {(r["variant"], r["agents"], r["reward"], r["seed"]) for r in done}
    jobs = [(v, int(n), r, 1000 + s) for v in names for n in args.agents.split(",")
            for r in args.rewards.split(",") for s in range(args.seeds)]
    todo = [j for j in jobs if j not in have]
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(args.workers) as pool, args.out.open("a") as fh:
        futs = [pool.submit(run_one, *j) for j in todo]
        for i, fut in enumerate(as_completed(futs), 1):
            row = fut.result()
            fh.write(json.dumps(row) + "\n")
            fh.flush()
            done.append(row)
            print(f"[{i}/{len(todo)}] {row}", flush=True)
    print("\n| change | N | reward | F (mean ± std over seeds) | seeds |\n|---|---|---|---|---|")
    for v in names:
        for n in args.agents.split(","):
            for r in args.rewards.split(","):
                f = [x["mean_f"] for x in done if (x["variant"], x["agents"], x["reward"]) == (v, int(n), r)]
                if f:
                    print(f"| {v} | {n} | {r} | {np.mean(f):.2f} ± {np.std(f):.2f} | {len(f)} |")


if __name__ == "__main__":
    main()
