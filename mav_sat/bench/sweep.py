"""Speed-up of the local process pool: a 16-task sweep on every core against one process.

Both timings use the same code path (``run_tasks`` with a ``LocalBackend``), one with a single
worker process and one with a worker per core, each into a fresh directory, so start-up
(spawn, numba cache load) is counted on both sides. Prints both wall times and the ratio.

    .venv/bin/python tools/bench_sweep.py [--tasks 16] [--episodes 5000] [--agents 4]

Writes results/bench_sweep.json and .md (mav_sat.experiments.harness.provenance).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

from mav_sat._util.cli_options import RawDescriptionHelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.sweep import Grid, LocalBackend, default_workers, run_tasks


def timed_sweep(grid: Grid, workers: int, out: Path) -> tuple[float, float]:
    """Wall time of the sweep and the CPU seconds its tasks got per wall second."""
    t0 = time.perf_counter()
    rep = run_tasks(grid.train_tasks(), out, LocalBackend(workers), progress=False)
    if not rep.ok:
        raise SystemExit(f"bench_sweep: tasks failed: {rep.failed}")
    wall = time.perf_counter() - t0
    return wall, rep.task_cpu_s / wall


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=RawDescriptionHelpFormatter)
    p.add_argument("--tasks", type=int, default=16, help="number of training tasks (even)")
    p.add_argument("--episodes", type=int, default=5000, help="training episodes per task")
    p.add_argument("--agents", type=int, default=4, help="team size N")
    p.add_argument("--workers", type=int, default=None, help="pool size (default: every core)")
    provenance.add_result_options(p)
    a = p.parse_args(argv)
    if a.tasks < 2 or a.tasks % 2:
        p.error("--tasks must be an even number >= 2 (half G, half D)")
    grid = Grid(agents=(a.agents,), rewards=("G", "D"), runs=a.tasks // 2, episodes=a.episodes,
                final_eval_episodes=200)
    workers = a.workers or default_workers()
    run = provenance.start_cli("bench_sweep", a, argv)
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        load0 = os.getloadavg()[0]
        one, one_busy = timed_sweep(grid, 1, Path(tmp) / "one")
        pool, pool_busy = timed_sweep(grid, workers, Path(tmp) / "pool")
    lines = [f"{a.tasks} tasks x {a.episodes} episodes, N={a.agents}: one process {one:.1f} s wall, "
             f"pool of {workers} {pool:.1f} s wall (both measured in this run); speed-up {one / pool:.2f}x",
             # if the tasks got fewer CPU-seconds per second than there are workers, other processes
             # (or start-up) held the cores: the speed-up is then the machine's, not the pool's
             f"task CPU per wall second: one process {one_busy:.2f}, pool {pool_busy:.2f} (of {workers}); "
             f"1-minute load average before: {load0:.2f} on {os.cpu_count()} cores"]
    print("\n".join(lines))
    figures = {"one_process_wall_s": one, "pool_wall_s": pool, "speedup_pool_to_one": one / pool,
               "workers": workers, "task_cpu_per_wall_s_one": one_busy, "task_cpu_per_wall_s_pool": pool_busy}
    config = {"tasks": a.tasks, "episodes": a.episodes, "agents": a.agents, "workers": workers,
              "final_eval_episodes": 200}
    print(f"-> {provenance.write_result(run, figures, lines, a.results, config)}")
    return 0

