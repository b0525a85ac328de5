"""The paper's evaluation, end to end: Table 1 and Figs. 2-4 from one resumable sweep.

Runs ``runs`` independent trainings for every N in ``agents`` and reward in {G, D}
(:class:`mav_sat.experiments.harness.sweep.Grid`), scores each run's greedy team on the run's own evaluation
episodes, solves P1 on the same episodes (and on the learning curve's), then writes:

* ``table1.json`` / ``table1.md``: per N and method (G, D, P1) mean and std over runs of the
  runs' mean F, the percentage of P1, the paper's values beside them, the checks (D above G;
  within the paper's spread or better) and the measured wall and CPU time;
* ``fig2_n{N}.png``: learning curves normalised by P1 on the curve's episodes, median
  filtered, mean and ± 1 std over runs, G and D;
* ``fig3_n{N}_d.png``: the paper's Fig. 3 episode flown by run ``fig3_run``'s D policy, in
  three periods;
* ``fig4_n{N}.png``: visits per square metre for P1, G and D.

Task results (policies, metrics) live in the git-ignored ``run_dir``; an interrupted
reproduction started again skips every finished task, so it resumes where it stopped and
produces the same table.
"""

from __future__ import annotations

import json
import logging
import os
import resource
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.fileio import atomic_write_text
from mav_sat.experiments.harness import provenance
from mav_sat.experiments.harness.sweep import Grid, Overrides, file_path, run_tasks
from mav_sat.experiments.harness.sweep.engine import Backend
from mav_sat.experiments.studies import figures
from mav_sat.experiments.studies.paper import paper_value

log = logging.getLogger(__name__)
METHODS = ("G", "D", "P1")


@dataclass(frozen=True)
class ReproduceConfig:
    """What to reproduce (defaults: the paper's whole evaluation).

    Attributes:
        runs: Independent runs per N and reward.
        episodes: Training episodes per run.
        agents: Team sizes N.
        eval_episodes: Evaluation episodes per run (the same for G, D and P1 of a run).
        base_seed: Run ``r`` trains with seed ``base_seed + r``.
        overrides: Config field overrides (``--set``).
        filter_size: Median filter width of the learning curves (curve points).
        fig3_run: Run whose D policy flies the Fig. 3 episode.
    """

    runs: int = 20
    episodes: int = 100_000
    agents: tuple[int, ...] = (2, 4)
    eval_episodes: int = 1000
    base_seed: int = 0
    overrides: Overrides = field(default_factory=Overrides)
    filter_size: int = 5
    fig3_run: int = 0

    def grid(self) -> Grid:
        return Grid(agents=self.agents, rewards=("G", "D"), runs=self.runs, episodes=self.episodes,
                    targets=2, base_seed=self.base_seed, final_eval_episodes=self.eval_episodes,
                    overrides=self.overrides)


def _cpu_now() -> tuple[float, float]:
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime, kids.ru_utime + kids.ru_stime


def reproduce(
    config: ReproduceConfig, run_dir: Path, out_dir: Path, backend: Backend, retries: int = 2,
    progress: bool = True, command: str | None = None, commit: str | None = None,
) -> dict[str, Any]:
    """Run (or resume) the reproduction and write the table and figures; returns table1.json.

    ``commit``: what the table names as the code's commit (default: the source tree's, from
    :func:`mav_sat.experiments.harness.provenance.tree_state`, ending ``+dirty`` when the tree has
    uncommitted changes outside ``results/`` and ``runs/``; the table then opens with a warning).

    Raises:
        RuntimeError: some task failed every attempt (finished ones stay stored).
    """
    start_wall_s = time.perf_counter()
    cpu0 = _cpu_now()
    load0 = os.getloadavg()
    if commit is None:
        tree = provenance.tree_state()
        commit = tree.commit + ("+dirty" if tree.dirty else "")
    grid = config.grid()
    if config.fig3_run >= config.runs:
        raise ValueError(f"fig3_run {config.fig3_run} must be < runs {config.runs}")
    tasks = grid.train_tasks() + grid.p1_tasks(curve=True)
    report = run_tasks(tasks, run_dir, backend, retries=retries, progress=progress, desc="reproduce",
                       manifest={"reproduce": {**grid.to_dict(), "filter_size": config.filter_size}})
    if report.failed:
        raise RuntimeError(f"{len(report.failed)} task(s) failed ({', '.join(sorted(report.failed))}); "
                           f"see {run_dir / 'failed.json'}; run again to retry them")
    res = report.results
    rows = table_rows(grid, res)
    out_dir.mkdir(parents=True, exist_ok=True)
    written = write_figures(config, grid, res, run_dir, out_dir)
    elapsed_wall_s = time.perf_counter() - start_wall_s
    cpu1 = _cpu_now()
    all_task_cpu = sum(r["run"]["cpu_s"] for r in res.values())
    table = {
        "rows": rows,
        "checks": checks(grid, rows),
        "config": {"runs": config.runs, "episodes": config.episodes, "agents": list(config.agents),
                   "targets": 2, "eval_episodes_per_run": config.eval_episodes,
                   "base_seed": config.base_seed, "seeds": "run r trains with seed base + r; evaluates "
                   "on episodes of seed 1000000 + base + r (G, D and P1 alike)",
                   "overrides": config.overrides.to_dict(), "std": "over runs, ddof = 0",
                   "pct_of_p1": "100 * mean F / mean P1 on the same episodes"},
        "timing": {
            "wall_s": round(elapsed_wall_s, 1), "driver_and_local_workers_cpu_s": round(
                (cpu1[0] - cpu0[0]) + (cpu1[1] - cpu0[1]), 1),
            "task_cpu_s_this_call": round(report.task_cpu_s, 1),
            "task_cpu_s_all_tasks": round(all_task_cpu, 1),
            "tasks_run": len(report.ran), "tasks_resumed": len(report.skipped),
            "complete_run_in_this_call": not report.skipped, "backend": backend.name,
            "cores": os.cpu_count(), "load_avg_1min_start": round(load0[0], 2),
            "load_avg_1min_end": round(os.getloadavg()[0], 2),
        },
        "command": command, "commit": commit, "figures": written,
    }
    atomic_write_text(out_dir / "table1.json", json.dumps(table, indent=1) + "\n")
    atomic_write_text(out_dir / "table1.md", table_markdown(table))
    return table


# -- the table ---------------------------------------------------------------------------
def _per_run(grid: Grid, res: dict[str, dict[str, Any]], n: int, method: str) -> list[float]:
    keys = [grid.p1_key(n, r) if method == "P1" else grid.train_key(n, method, r) for r in range(grid.runs)]
    return [float(res[k]["metrics"]["mean_f"]) for k in keys]


def table_rows(grid: Grid, res: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per N and method: mean and std over runs of the runs' mean F, beside the paper."""
    rows = []
    for n in grid.agents:
        p1 = np.mean(_per_run(grid, res, n, "P1"))
        paper_p1 = paper_value(n, "P1")
        for method in METHODS:
            per_run = _per_run(grid, res, n, method)
            mean = float(np.mean(per_run))
            paper = paper_value(n, method)
            row: dict[str, Any] = {
                "agents": n, "method": method, "mean_f": round(mean, 3), "std_f": round(float(np.std(per_run)), 3),
                "pct_of_p1": round(100.0 * mean / p1, 2), "runs": len(per_run),
                "paper_mean_f": paper[0] if paper else None, "paper_std_f": paper[1] if paper else None,
                "paper_pct_of_p1": round(100.0 * paper[0] / paper_p1[0], 2) if paper and paper_p1 else None,
                "per_run_f": [round(v, 3) for v in per_run],
            }
            if paper:
                lo, hi = paper[0] - paper[1], paper[0] + paper[1]
                # learning methods: at least the paper's mean - std; P1 is an optimum: within ± std
                row["within_paper_spread_or_better"] = bool(mean >= lo if method != "P1" else lo <= mean <= hi)
            if method == "P1":
                statuses: dict[str, int] = {}
                for r in range(grid.runs):
                    for s, c in res[grid.p1_key(n, r)]["metrics"]["status"].items():
                        statuses[s] = statuses.get(s, 0) + c
                row["p1_status"] = statuses
            rows.append(row)
    return rows


def checks(grid: Grid, rows: list[dict[str, Any]]) -> dict[str, Any]:
    by = {(r["agents"], r["method"]): r for r in rows}
    return {
        "d_above_g": {str(n): by[(n, "D")]["mean_f"] > by[(n, "G")]["mean_f"] for n in grid.agents},
        "within_paper_spread_or_better": {f"N{r['agents']}_{r['method']}": r["within_paper_spread_or_better"]
                                          for r in rows if "within_paper_spread_or_better" in r},
    }


def table_markdown(table: dict[str, Any]) -> str:
    cfg, tm = table["config"], table["timing"]
    lines = []
    if str(table["commit"]).endswith("+dirty") or table["commit"] == "unknown":
        lines += [f"**DIRTY TREE: reproduced on uncommitted changes ({table['commit']}); this table is not "
                  "reproducible from a commit.**", ""]
    lines += [
        "# Table 1, reproduced",
        "",
        f"Mean F ± std over {cfg['runs']} independent runs per row (std over runs, ddof = 0). Each run "
        f"trains {cfg['episodes']:,} episodes; its greedy team is scored on {cfg['eval_episodes_per_run']:,} "
        "evaluation episodes of its own, and P1 (optimum with known target trajectories) is solved on the "
        "same episodes. % of P1 = 100 × mean F / mean P1. Paper values: Valianti et al., Table 1.",
        "",
        "| N | method | reproduced F | % of P1 | paper F | paper % of P1 | within paper spread or better |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in table["rows"]:
        paper = f"{r['paper_mean_f']:.2f} ± {r['paper_std_f']:.2f}" if r["paper_mean_f"] is not None else "–"
        ppct = f"{r['paper_pct_of_p1']:.1f}" if r["paper_pct_of_p1"] is not None else "–"
        ok = {True: "yes", False: "no"}.get(r.get("within_paper_spread_or_better"), "–")
        lines.append(f"| {r['agents']} | {r['method']} | {r['mean_f']:.2f} ± {r['std_f']:.2f} | "
                     f"{r['pct_of_p1']:.1f} | {paper} | {ppct} | {ok} |")
    dag = ", ".join(f"N = {n}: {'yes' if v else 'NO'}" for n, v in table["checks"]["d_above_g"].items())
    lines += [
        "",
        f"D above G: {dag}.",
        "",
        "## Run",
        "",
        f"- Command: `{table['command']}`" if table.get("command") else "- Command: (library call)",
        f"- Wall time: {tm['wall_s']:.1f} s ({tm['wall_s'] / 60:.1f} min) on {tm['cores']} cores, backend "
        f"{tm['backend']}; {tm['tasks_run']} tasks run, {tm['tasks_resumed']} resumed from an earlier call"
        + ("" if tm["complete_run_in_this_call"] else " (so this wall time is not that of a full run)") + ".",
        f"- CPU time: {tm['driver_and_local_workers_cpu_s']:.1f} s (driver and local worker processes, "
        f"including start-up); {tm['task_cpu_s_all_tasks']:.1f} s inside the tasks themselves.",
        f"- 1-minute load average at start {tm['load_avg_1min_start']:.2f}, at end {tm['load_avg_1min_end']:.2f}"
        " (other processes on the machine inflate the wall time).",
        f"- Commit: {table['commit']}",
        f"- Figures: {', '.join(table['figures'])}",
        "",
    ]
    return "\n".join(lines)


# -- the figures -------------------------------------------------------------------------
def write_figures(config: ReproduceConfig, grid: Grid, res: dict[str, dict[str, Any]], run_dir: Path,
                  out_dir: Path) -> list[str]:
    from mav_sat.learning.episodes import fig3_episode
    from mav_sat.learning.training import greedy_scores
    from mav_sat.policy import load_policy

    written = []
    for n in grid.agents:
        curves: dict[str, np.ndarray] = {}
        curve0 = res[grid.train_key(n, grid.rewards[0], 0)]["metrics"]["curve"]
        episodes = np.array([p["episode"] for p in curve0], dtype=float)
        for reward in grid.rewards:
            rows = [res[grid.train_key(n, reward, r)]["metrics"]["curve"] for r in range(grid.runs)]
            curves[reward] = np.array([[p["eval_f"] for p in run] for run in rows], dtype=float)
        p1_curve = float(res[grid.p1_key(n, None)]["metrics"]["mean_f"])
        paper_p1 = paper_value(n, "P1")
        paper: dict[str, float] = {m: v[0] / paper_p1[0] for m in grid.rewards if (v := paper_value(n, m)) and paper_p1}
        name = f"fig2_n{n}.png"
        figures.plot_learning_curves(out_dir / name, episodes, curves, n, config.filter_size, p1_curve,
                                     paper=paper)
        written.append(name)

    n = 4 if 4 in grid.agents else max(grid.agents)
    sc = grid.scenario(n)
    key = grid.train_key(n, "D", config.fig3_run)
    policy = load_policy(file_path(run_dir, key, "policy.npz"), expect_scenario=sc)
    ep = fig3_episode()
    traj = ep.trajectories(sc)
    f, pos, _, det = greedy_scores(sc, policy.coder, policy.weights, traj, policy.empty_distance_m, record=True)
    t = sc.horizon_steps
    cuts = [round(k * t / 3) for k in range(4)]
    periods = [(cuts[k], cuts[k + 1]) for k in range(3)]
    first = []
    for i in range(sc.n_targets):
        steps = np.nonzero(det[0, 1:, :, i].any(axis=-1))[0]
        first.append(f"T{i + 1} at t = {steps[0] + 1}" if steps.size else f"T{i + 1} never")
    name = f"fig3_n{n}_d.png"
    figures.plot_episode_periods(
        out_dir / name, pos[0], traj[0], det[0], ep.pois_m[0], (sc.area_x_m, sc.area_y_m),
        sc.detection_radius_m, periods,
        f"Fig. 3 episode, N = {n}, reward D (run {config.fig3_run}): F = {f[0]:g} of {sc.max_f}; "
        f"first detected: {', '.join(first)}")
    written.append(name)

    per_episode = grid.runs * grid.final_eval_episodes
    def visits(keys: list[str]) -> np.ndarray:
        return np.sum([np.array(res[k]["metrics"]["visits"], dtype=float) for k in keys], axis=0)

    maps = {"P1": visits([grid.p1_key(n, r) for r in range(grid.runs)])}
    for reward in grid.rewards:
        maps[reward] = visits([grid.train_key(n, reward, r) for r in range(grid.runs)])
    mean_f = {m: float(np.mean(_per_run(grid, res, n, m))) for m in maps}
    maps = {f"{m} (mean F = {mean_f[m]:.2f})": v / per_episode for m, v in maps.items()}
    name = f"fig4_n{n}.png"
    figures.plot_visit_maps(out_dir / name, maps, (sc.area_x_m, sc.area_y_m),
                            f"Agent visits, N = {n}, {grid.runs} runs × {grid.final_eval_episodes} "
                            "evaluation episodes (steps 1..T)")
    written.append(name)
    return written
