"""The policies beyond the paper: shipping one seed of each configuration of the beyond
study, and its figure (learned F / P1 beside the paper's method).

``python tools/ship_beyond.py`` (:func:`ship_main`):
Ship the beyond-the-paper policies: copy one seed of each configuration out of the beyond study
and score it against P1 (``mav-sat evaluate --p1``).

For each configuration this copies ``<work>/policies/<variant>/<config>_seed<seed>.npz`` (written
by ``tools/ablation.py --beyond``) to ``policies/beyond/<name>.npz`` and runs
``mav-sat evaluate --policy FILE --episodes 200 --seed 999 --p1 --json`` on it; the JSON lines go
to ``results/beyond_evaluate.jsonl``. The shipped seed is fixed in advance (``--seed``, default 1,
the first one), not picked on any score.

    python tools/ship_beyond.py --work runs/beyond --configs n4_m4,n8_m4

``python tools/plot_beyond.py`` (:func:`plot_main`):
F / P1 of the paper's method and of the ``scaled`` method per configuration.

Reads the paper's ratios from ``results/scaling.md`` (the scaling study) and the beyond ratios
from ``results/beyond_scaled.md`` (``tools/ablation.py --beyond`` tables, same 500 evaluation
episodes), and draws them side by side with the target ratios into ``results/beyond_ratio.png``.

    python tools/plot_beyond.py
"""

from __future__ import annotations

import argparse
import io
import json
import shutil
import subprocess
import sys
from pathlib import Path

from mav_sat._util.cli_options import HelpFormatter
from mav_sat._util.fileio import atomic_write_bytes, atomic_write_text

#: The first lines of the two tools' help.
SHIP_DESCRIPTION = ("Ship the beyond-the-paper policies: copy one seed of each configuration out of the beyond "
                    "study and score it against P1.")
PLOT_DESCRIPTION = "F / P1 of the paper's method and of the ``scaled`` method per configuration."

#: scaling configuration -> shipped file name (policies/beyond/<name>.npz)
NAMES = {"n4_m4": "n4_m4", "n8_m4": "n8_m4", "n16_m8": "n16_m8", "n8_m4_100m_t60": "n8_m4_area100"}


def ship_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=SHIP_DESCRIPTION, formatter_class=HelpFormatter)
    ap.add_argument("--work", type=Path, default=Path("runs/beyond"), help="task results of the study (read)")
    ap.add_argument("--variant", default="scaled_tile_widths_with_the_area_shaping_0_05_m", help="variant slug")
    ap.add_argument("--configs", default="n4_m4,n8_m4", help="comma-separated scaling configurations to ship")
    ap.add_argument("--seed", type=int, default=1, help="the seed shipped (fixed, not chosen on a score)")
    ap.add_argument("--dest", type=Path, default=Path("policies/beyond"), help="folder the policies are written to")
    ap.add_argument("--evaluations", type=Path, default=Path("results/beyond_evaluate.jsonl"),
                    help="JSON-lines file the shipped policies' evaluations are appended to")
    args = ap.parse_args(argv)
    lines = []
    for c in args.configs.split(","):
        if c not in NAMES:
            ap.error(f"unknown configuration {c!r}; known: {list(NAMES)}")
        src = args.work / "policies" / args.variant / f"{c}_seed{args.seed}.npz"
        if not src.is_file():
            ap.error(f"{src} does not exist: run tools/ablation.py --beyond for {c} first")
        dst = args.dest / f"{NAMES[c]}.npz"
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
        cmd = [sys.executable, "-m", "mav_sat.cli", "evaluate", "--policy", str(dst), "--episodes", "200",
               "--seed", "999", "--p1", "--json"]
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=1800, check=True).stdout
        res = json.loads(out.strip().splitlines()[-1])
        row = {"file": str(dst), "config": c, "seed": args.seed, "command": " ".join(["mav-sat", *cmd[3:]]),
               **{k: res[k] for k in ("mean_f", "p1_mean_f", "f_over_p1") if k in res}}
        print(json.dumps(row))
        lines.append(json.dumps(row))
    old = args.evaluations.read_text().splitlines() if args.evaluations.is_file() else []
    keep = [ln for ln in old if json.loads(ln)["file"] not in {json.loads(x)["file"] for x in lines}]
    atomic_write_text(args.evaluations, "\n".join(keep + lines) + "\n")
    return 0


#: (N, M, area side) of results/scaling.md -> configuration name, label, target ratio
CONFIGS = {(4, 4, 50): ("n4_m4", "N4 M4", 0.85), (8, 4, 50): ("n8_m4", "N8 M4", 0.85),
           (16, 8, 50): ("n16_m8", "N16 M8", 0.85), (8, 4, 100): ("n8_m4_100m_t60", "N8 M4\n100 m, T 60", 0.60)}


def _cells(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def plot_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=PLOT_DESCRIPTION, formatter_class=HelpFormatter)
    ap.add_argument("--scaling-table", type=Path, default=Path("results/scaling.md"), help="the scaling table to read")
    ap.add_argument("--beyond-table", type=Path, default=Path("results/beyond_scaled.md"),
                    help="the beyond table to read")
    ap.add_argument("--out", type=Path, default=Path("results/beyond_ratio.png"), help="the figure to write")
    args = ap.parse_args(argv)
    paper: dict[str, float] = {}
    for line in args.scaling_table.read_text().splitlines():
        c = _cells(line)
        if len(c) > 10 and c[0].isdigit() and c[4] == "D":
            key = (int(c[0]), int(c[1]), int(float(c[2].split()[0])))
            if key in CONFIGS:
                paper[CONFIGS[key][0]] = float(c[10].rstrip(" %")) / 100
    beyond: dict[str, float] = {}
    for line in args.beyond_table.read_text().splitlines():
        c = _cells(line)
        if len(c) == 8 and c[5].endswith("%"):  # a later row of a configuration replaces an earlier one
            beyond[c[1]] = float(c[5].rstrip(" %")) / 100
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [v for v in CONFIGS.values() if v[0] in paper]
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    x = range(len(names))
    ax.bar([i - 0.2 for i in x], [paper[n] for n, _, _ in names], 0.4, label="paper's method", color="0.6")
    ax.bar([i + 0.2 for i in x], [beyond.get(n, 0.0) for n, _, _ in names], 0.4,
           label="scaled (issue 15; 2^8 rows for N16 M8,\n2^8 rows and 1M episodes for N4 M4)", color="C0")
    for i, (n, _, target) in enumerate(names):
        ax.hlines(target, i - 0.45, i + 0.45, colors="C3", linestyles="--", label="target" if i == 0 else "_nolegend_")
        if n not in beyond:
            ax.text(i + 0.2, 0.02, "not run", ha="center", rotation=90, fontsize=8)
    ax.set_xticks(list(x), [lab for _, lab, _ in names])
    ax.set_ylabel("learned F / P1 (500 evaluation episodes)")
    ax.set_ylim(0, 1.15)
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8, loc="upper center", ncol=3)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    atomic_write_bytes(args.out, buf.getvalue())
    print(f"wrote {args.out}")
    return 0
