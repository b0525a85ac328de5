"""``mav-sat reproduce``: the paper's Table 1 and Figs. 2-4, resumable, over all cores."""

from __future__ import annotations

import argparse
import contextlib
import shlex
import sys
from pathlib import Path

from mav_sat.commands.sweep import add_backend_arguments, csv_list
from mav_sat.errors import ExitCode, user_values

HELP = ("reproduce the paper's evaluation (20 runs x N in {2, 4} x reward in {G, D}, P1 on the same "
        "episodes): table1.md, table1.json and the Fig. 2-4 PNGs in runs/reproduce/results (--out results: over "
        "the shipped ones); resumes after an interruption")


def add_arguments(p: argparse.ArgumentParser) -> None:
    from mav_sat.experiments.studies.reproduce import ReproduceConfig

    d = ReproduceConfig()
    p.add_argument("--runs", type=int, default=d.runs, help="independent runs per N and reward")
    p.add_argument("--episodes", type=int, default=d.episodes, help="training episodes per run")
    p.add_argument("--agents", type=csv_list(int), default=",".join(str(n) for n in d.agents),
                   metavar="N[,N...]", help="team sizes")
    p.add_argument("--eval-episodes", type=int, default=d.eval_episodes, metavar="K",
                   help="evaluation episodes per run (G, D and P1 on the same ones)")
    p.add_argument("--seed", type=int, default=d.base_seed, help="base seed: run r trains with seed base + r")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a TrainConfig, Scenario or TileCoderConfig field (repeatable)")
    p.add_argument("--filter-size", type=int, default=d.filter_size,
                   help="median filter width of the Fig. 2 curves (curve points)")
    p.add_argument("--run-dir", type=Path, default=Path("runs/reproduce"),
                   help="where task results (policies, metrics) go; git-ignored")
    p.add_argument("--out", type=Path, default=Path("runs/reproduce/results"),
                   help="where the table and figures go (git-ignored by default; --out results replaces the "
                        "shipped ones)")
    p.add_argument("--allow-dirty", action="store_true",
                   help="run on a source tree with uncommitted changes; the table's commit then ends +dirty")
    add_backend_arguments(p)


def run(args: argparse.Namespace) -> int:
    # A table names the commit it was made on: refuse uncommitted code (a UserError, exit 2),
    # as the benchmarks do.
    from mav_sat.experiments.harness import provenance

    tree = provenance.start("reproduce", allow_dirty=args.allow_dirty).tree
    from mav_sat.experiments.harness.sweep import make_backend, parse_overrides
    from mav_sat.experiments.studies.reproduce import ReproduceConfig, reproduce

    with user_values():
        cfg = ReproduceConfig(runs=args.runs, episodes=args.episodes, agents=tuple(args.agents),
                              eval_episodes=args.eval_episodes, base_seed=args.seed,
                              overrides=parse_overrides(args.overrides), filter_size=args.filter_size)
        cfg.grid().train_tasks()  # validate every run's configuration before starting workers
        backend = make_backend(args.executor, workers=args.workers, address=args.address,
                               ship_code=args.ray_ship_code)
    command = _command_line(sys.argv)
    try:
        with contextlib.redirect_stdout(sys.stderr):  # Ray's cluster events: see commands/sweep.py
            table = reproduce(cfg, args.run_dir, args.out, backend, retries=args.retries,
                              progress=not args.no_progress, command=command,
                              commit=tree.commit + ("+dirty" if tree.dirty else ""))
    except RuntimeError as exc:
        print(f"mav-sat reproduce: {exc}", file=sys.stderr)
        return int(ExitCode.INCOMPLETE)
    print((args.out / "table1.md").read_text(encoding="utf-8"))
    bad = [k for k, v in table["checks"]["d_above_g"].items() if not v]
    if bad:
        print(f"mav-sat reproduce: the check D above G failed for {', '.join(map(str, bad))}", file=sys.stderr)
        return int(ExitCode.INCOMPLETE)
    return 0


def _command_line(argv: list[str]) -> str | None:
    """How this reproduction was started, for table1.md (None when called as a library)."""
    name = Path(argv[0]).name if argv else ""
    if name == "mav-sat" and "reproduce" in argv:
        return " ".join(shlex.quote(a) for a in ["mav-sat", *argv[1:]])
    if name == "reproduce.py":
        return " ".join(shlex.quote(a) for a in ["python", "tools/reproduce.py", *argv[1:]])
    return None
