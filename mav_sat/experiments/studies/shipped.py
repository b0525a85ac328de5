"""Train the shipped policies: several seeds per configuration, pick one on validation episodes.

For each of n2_g, n2_d, n4_g, n4_d this runs ``mav-sat train`` (paper hyper-parameters, 1e5
episodes) for seeds 1..K into ``runs/shipped/``, scores every seed's greedy team on 1000
*validation* episodes (seed 777) and on the 1000 *test* episodes every tool uses (seed 12345),
copies the seed best on validation to ``policies/`` with its learning curve, and prints the
Markdown table for ``policies/README.md`` (test scores of all seeds, so the selection is in
plain view). The test episodes never take part in the choice.

Each file records the commit that trained it, so the tool refuses a dirty tree, trains every
seed of every configuration before it copies anything to ``--dest`` (a copy dirties the tree),
and trains again a seed file in ``--work`` that another commit made.

    python tools/train_shipped.py --seeds 5

``--configs`` trains other configurations instead, each ``N:M:REWARD`` (targets from all
sides when M > 2), named ``nN_mM_reward``, and also reports P1 on the test episodes:

    python tools/train_shipped.py --seeds 5 --work runs/n8 --configs 8:2:D,8:4:D
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.cli import main as cli
from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.training import evaluate_policy, git_commit, sidecar_paths
from mav_sat.policy import load_policy

CONFIGS = [(2, "G"), (2, "D"), (4, "G"), (4, "D")]
VALIDATION_SEED = 777
TEST_SEED = 12345


def _clean_commit() -> str:
    """HEAD of this tree, or exit: a shipped file names the commit that trained it, so the
    tree must be clean (``runs/`` is git-ignored; nothing else may be changed)."""
    commit = git_commit()
    if commit == "unknown" or commit.endswith("+dirty"):
        raise SystemExit(f"error: the source tree is {'no git checkout' if commit == 'unknown' else 'dirty'} "
                         f"({commit}); commit first: each shipped file records the commit that trained it")
    return commit


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--seeds", type=int, default=5, help="training runs (seeds) per configuration")
    ap.add_argument("--work", type=Path, default=Path("runs/shipped"), help="task results (resume from here)")
    ap.add_argument("--dest", type=Path, default=Path("policies"), help="folder the shipped policies are written to")
    ap.add_argument("--configs", default=None,
                    help="N:M:REWARD,... instead of the paper's four (all sides when M > 2)")
    return ap


def _train_every_seed(configs: list[tuple[int, int, str, str, list[str]]], seeds: int, work: Path,
                      commit: str) -> dict[str, list[tuple[int, Path, list[str]]]]:
    """Seeds 1..``seeds`` of every configuration trained into ``work`` (kept when ``commit`` made
    them); per configuration name, ``(seed, file, the train command)``."""
    # every seed of every configuration is trained before anything is copied to --dest: a copy
    # changes the tree, and a training after it would record a +dirty commit
    trained: dict[str, list[tuple[int, Path, list[str]]]] = {}
    for n, _m, reward, name, extra in configs:
        for seed in range(1, seeds + 1):
            out = work / f"{name}_s{seed}.npz"
            cmd = ["train", "--agents", str(n), *extra, "--reward", reward, "--episodes", "100000",
                   "--seed", str(seed), "--out", str(out), "--no-progress"]
            if out.exists() and load_policy(out).commit != commit:  # from other code: train again
                print(f"{out} was trained on {load_policy(out).commit}, not {commit}: training it again", flush=True)
                out.unlink()
            if not out.exists():
                t0 = time.perf_counter()
                if cli(cmd) != 0:
                    raise SystemExit(f"training failed: mav-sat {' '.join(cmd)}")
                print(f"{name} seed {seed}: {time.perf_counter() - t0:.1f} s", flush=True)
            trained.setdefault(name, []).append((seed, out, cmd))
    for _n, _m, _r, name, _e in configs:
        for _seed, out, _cmd in trained[name]:
            if load_policy(out).commit != commit:
                raise SystemExit(f"error: {out} records commit {load_policy(out).commit}, not {commit}")
    return trained


def _print_table(rows: list[dict[str, Any]], with_p1: bool) -> None:
    """The Markdown table for policies/README.md: every seed's test score beside the chosen one's."""
    p1_head = " P1 on the same episodes | file size |" if with_p1 else ""
    print("\n| file | command | seed | training time | F on 1000 test episodes (seed 12345) |"
          " all seeds 1..K on the same episodes |" + p1_head + "\n|---|---|---|---|---|---|"
          + ("---|---|" if with_p1 else ""))
    for r in rows:
        p1_col = ""
        if r.get("p1") is not None:
            p1 = r["p1"]
            proof = "all optimal" if p1["p1_all_optimal"] else f"max gap {100 * p1['p1_gap_max']:.1f} %"
            p1_col = (f" {p1['p1_f']:.2f} ± {p1['p1_std']:.2f} ({'/'.join(p1['p1_methods'])}, {proof}) |"
                      f" {p1['file_bytes'] / 1e6:.2f} MB |")
        print(f"| `{r['name']}.npz` | `{r['command']}` | {r['best_seed']} | {r['train_wall_s']:.1f} s | "
              f"{r['test_f']:.2f} ± {r['test_std']:.2f} | {r['all_seeds_mean']:.2f} ± {r['all_seeds_std']:.2f} "
              f"({', '.join(f'{v:.2f}' for v in r['all_seeds_test_f'])}) |" + p1_col)


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    commit = _clean_commit()
    rows: list[dict[str, Any]] = []
    configs: list[tuple[int, int, str, str, list[str]]] = [(n, 2, r, f"n{n}_{r.lower()}", []) for n, r in CONFIGS]
    if args.configs:
        configs = []
        for item in args.configs.split(","):
            n_s, m_s, r = item.split(":")
            extra = ["--targets", m_s] + (["--target-entry", "all_sides"] if int(m_s) > 2 else [])
            configs.append((int(n_s), int(m_s), r.upper(), f"n{n_s}_m{m_s}_{r.lower()}", extra))
    trained = _train_every_seed(configs, args.seeds, args.work, commit)
    for n, m, reward, name, extra in configs:
        results: list[dict[str, Any]] = []
        for seed, out, cmd in trained[name]:
            pol = load_policy(out)
            val = evaluate_policy(pol, sample_episodes(pol.scenario, 1000, VALIDATION_SEED))
            test = evaluate_policy(pol, sample_episodes(pol.scenario, 1000, TEST_SEED))
            results.append({"seed": seed, "validation_f": float(val.mean()), "test_f": float(test.mean()),
                            "test_std": float(test.std()), "train_wall_s": pol.extra.get("train_wall_s"),
                            "path": out, "cmd": cmd})
        best = max(results, key=lambda r: r["validation_f"])
        dest = args.dest / f"{name}.npz"
        shutil.copyfile(best["path"], dest)
        for key in ("curve_csv", "curve_png"):
            shutil.copyfile(sidecar_paths(best["path"])[key], sidecar_paths(dest)[key])
        test_all = [r["test_f"] for r in results]
        p1 = None
        if args.configs:
            from mav_sat.optimal import solve_episodes

            pol = load_policy(dest)
            res = solve_episodes(pol.scenario, sample_episodes(pol.scenario, 1000, TEST_SEED), time_limit_s=10.0)
            p1 = {"p1_f": res.mean_f, "p1_std": res.std_f, "p1_all_optimal": res.all_optimal,
                  "p1_gap_max": float(res.gap.max()), "p1_methods": sorted(set(res.method)),
                  "file_bytes": dest.stat().st_size}
        extra_s = "".join(f" {a}" for a in extra)
        rows.append({"name": name, "agents": n, "reward": reward, "best_seed": best["seed"],
                     "command": f"mav-sat train --agents {n}{extra_s} --reward {reward} --episodes 100000 "
                                f"--seed {best['seed']} --out {dest}",
                     "train_wall_s": best["train_wall_s"], "test_f": best["test_f"], "test_std": best["test_std"],
                     "validation_f": best["validation_f"], "all_seeds_test_f": test_all,
                     "all_seeds_mean": float(np.mean(test_all)), "all_seeds_std": float(np.std(test_all))})
        if args.configs:
            rows[-1].update({"targets": m, "p1": p1})
        print(json.dumps(rows[-1]), flush=True)
    _print_table(rows, bool(args.configs))
    return 0
