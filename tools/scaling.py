#!/usr/bin/env python3
"""Scaling study (issue 7): learned F against P1, step costs and memory as N and M grow.

The command line of :func:`mav_sat.experiments.studies.scaling.study`: every unit of work is a task of
the sweep engine under ``--work`` (one atomic JSON file each, with the code version), so a
killed study resumes and a code change recomputes; at the end it writes
``results/scaling.md`` and ``results/scaling_*.png``. Like every benchmark it refuses a source
tree with uncommitted changes unless ``--allow-dirty`` (then the report's commit ends ``+dirty``).

    python tools/scaling.py --jobs 2
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.sweep import default_workers
from mav_sat.experiments.studies.scaling import CONFIGS, study


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0], formatter_class=HelpFormatter)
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


if __name__ == "__main__":
    from mav_sat.errors import run_command

    raise SystemExit(run_command("tools/scaling.py", 0, main))  # the exit codes of mav_sat.errors.ExitCode
