"""``mav-sat sweep``: train a grid of runs (agents x rewards x runs) on local cores or Ray."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mav_sat._util.fileio import atomic_write_text
from mav_sat.errors import ExitCode, user_values

HELP = ("train every (agents, reward) pair RUNS times on a local process pool or a Ray cluster; "
        "resumable, each run's policy and metrics written atomically under --out")


def csv_list(kind: Callable[[str], Any]) -> Callable[[str], tuple[Any, ...]]:
    def parse(text: str) -> tuple[Any, ...]:
        try:
            vals = tuple(kind(v.strip()) for v in text.split(",") if v.strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}") from None
        if not vals:
            raise argparse.ArgumentTypeError("expected at least one value")
        return vals
    return parse


def add_backend_arguments(p: argparse.ArgumentParser) -> None:
    """Options shared by ``sweep`` and ``reproduce``."""
    from mav_sat.experiments.harness.sweep.backends import BACKENDS

    p.add_argument("--executor", choices=BACKENDS, default="local",
                   help="local: a process pool over this machine's cores; ray: tasks on a Ray cluster "
                        "(the 'ray' extra)")
    p.add_argument("--address", default=None,
                   help="Ray cluster address (e.g. 'auto', 'ray://head:10001'); default: start a local Ray")
    p.add_argument("--ray-ship-code", action=argparse.BooleanOptionalAction, default=True,
                   help="with --address: send this mav_sat to the cluster's nodes (Ray runtime_env "
                        "py_modules); --no-ray-ship-code for nodes whose image has the package")
    p.add_argument("--workers", type=int, default=None,
                   help="processes (local) or CPUs of a local Ray (default: every core)")
    p.add_argument("--retries", type=int, default=2, help="times a failed task is tried again")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--agents", type=csv_list(int), default="2,4", metavar="N[,N...]", help="team sizes")
    p.add_argument("--reward", type=csv_list(str), default="G,D", metavar="R[,R...]",
                   help="comma-separated rewards: D (difference), G (global)")
    p.add_argument("--runs", type=int, default=20, help="independent runs per (agents, reward)")
    p.add_argument("--episodes", type=int, default=100_000, help="training episodes per run")
    p.add_argument("--targets", type=int, default=2, help="number of rogue drones M")
    p.add_argument("--seed", type=int, default=0, help="base seed: run r trains with seed base + r")
    p.add_argument("--eval-episodes", type=int, default=1000, metavar="K",
                   help="score each final greedy policy on K episodes (seed 1000000 + base + r)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a TrainConfig, Scenario or TileCoderConfig field (repeatable), "
                        "e.g. --set gamma=0.95 --set detection_radius_m=6")
    p.add_argument("--out", type=Path, required=True, help="sweep directory")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    add_backend_arguments(p)


def run(args: argparse.Namespace) -> int:
    from mav_sat.experiments.harness.sweep import Grid, make_backend, parse_overrides, run_tasks
    from mav_sat.experiments.harness.sweep.grid import cell_summary

    with user_values():
        grid = Grid(agents=tuple(args.agents), rewards=tuple(args.reward), runs=args.runs,
                    episodes=args.episodes, targets=args.targets, base_seed=args.seed,
                    final_eval_episodes=args.eval_episodes, overrides=parse_overrides(args.overrides))
        grid.train_tasks()  # builds every run's configuration: refused values show here
        backend = make_backend(args.executor, workers=args.workers, address=args.address,
                               ship_code=args.ray_ship_code)
    out: Path = args.out
    # Ray prints a cluster's events (a node lost, ...) on the driver's stdout: send them to
    # stderr with the other diagnostics, so stdout carries only the summary (--json stays JSON)
    with contextlib.redirect_stdout(sys.stderr):
        report = run_tasks(grid.train_tasks(), out, backend, retries=args.retries,
                           progress=not args.no_progress, desc=f"sweep ({args.executor})",
                           manifest={"grid": grid.to_dict(), "backend": args.executor})
    rows = cell_summary(grid, report.results)
    summary = {"out": str(out), "tasks": len(report.results) + len(report.failed),
               "ran": len(report.ran), "skipped": len(report.skipped), "failed": report.failed,
               "wall_s": round(report.wall_s, 2), "task_cpu_s": round(report.task_cpu_s, 2),
               "retried": {k: report.results[k]["run"]["attempts"] for k in report.ran
                           if report.results[k]["run"]["attempts"] > 1},
               "stored_twice": len(report.ran) - len(set(report.ran)), "cells": rows}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1) + "\n")
    if args.json:
        print(json.dumps(summary))
    else:
        for r in rows:
            print(f"N={r['agents']} {r['reward']}: F = {r['mean_f']:.2f} ± {r['std_f']:.2f} "
                  f"over {r['runs']} run(s)")
        print(f"{len(report.ran)} task(s) run, {len(report.skipped)} already done, "
              f"{len(report.failed)} failed; {report.wall_s:.1f} s wall, {report.task_cpu_s:.1f} s task CPU; "
              f"results in {out}")
    if report.failed:
        print(f"mav-sat sweep: {len(report.failed)} task(s) failed: {', '.join(sorted(report.failed))}; "
              f"see {out / 'failed.json'}; run again to retry them", file=sys.stderr)
        return int(ExitCode.INCOMPLETE)
    return 0
