#!/usr/bin/env python3
"""Ablation study of the learning core: what each change does to greedy F, over seeds.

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
from pathlib import Path

from mav_sat._util.cli_options import HelpFormatter
from mav_sat._util.fileio import atomic_write_text
from mav_sat.errors import ExitCode
from mav_sat.experiments.harness.sweep import LocalBackend, default_workers, run_tasks
from mav_sat.experiments.studies.ablation import (
    BEYOND_VARIANTS,
    VARIANTS,
    beyond_table,
    beyond_tasks,
    run_ablation,
    table_markdown,
    tasks_for,
)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0], formatter_class=HelpFormatter)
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


if __name__ == "__main__":
    from mav_sat.errors import run_command

    raise SystemExit(run_command("tools/ablation.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
