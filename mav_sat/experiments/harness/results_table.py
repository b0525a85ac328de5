"""The README's results table, read from the stored results it cites.

Each row of the table under ``## Results`` names its source in the last column, as a link
``[<file>: <view>](<path>)``: a stored result (``results/<name>.json``, written by a benchmark
through :mod:`mav_sat.experiments.harness.provenance`, or ``results/table1.json`` by ``mav-sat
reproduce``) or a shipped policy (``policies/<name>.npz``, whose metadata holds its
evaluation). :func:`measured_text` makes the row's "measured" cell from that file with the
formatter registered for ``(<name>, <view>)`` in :data:`VIEWS`, and its "met" cell (whether
each target in the "target" cell is met, in the same order) with :data:`VERDICTS`;
``tests/test_readme_results.py`` fails when the README says anything else, and ``python
tools/readme_results.py --write`` rewrites both. No figure or verdict in the table is typed by
hand.

Never runs a benchmark; never imports MAVLink code.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["Row", "Source", "VIEWS", "VERDICTS", "results_rows", "load_source", "measured_text", "verdict_text",
           "source_commit", "rewrite_measured"]

Doc = dict[str, Any]
_LINK = re.compile(r"\[(?P<label>[^\]]+)\]\((?P<path>(?:results|policies)/[\w.-]+\.(?:json|npz))\)")


@dataclass(frozen=True)
class Source:
    """Attributes:
        path: the cited file, relative to the repository root.
        view: which figures of the file the row shows ("main" when the label has no ``: view``).
    """

    path: str
    view: str

    @property
    def name(self) -> str:
        return Path(self.path).stem


@dataclass(frozen=True)
class Row:
    """One row of the results table: its cells by column name, and the source it cites."""

    cells: dict[str, str]
    source: Source | None


def results_rows(readme: str) -> list[Row]:
    """The rows of the first table after the ``## Results`` heading.

    Raises:
        ValueError: no such table, or a row whose cell count differs from the header's.
    """
    m = re.search(r"^## Results\s*$", readme, flags=re.M)
    if not m:
        raise ValueError("README has no '## Results' section")
    lines = readme[m.end():].splitlines()
    table: list[list[str]] = []
    for line in lines:
        if line.startswith("|"):
            table.append([c.strip() for c in line.strip().strip("|").split("|")])
        elif table:
            break
        elif line.startswith("## "):
            break
    if len(table) < 3:
        raise ValueError("README's Results section has no table")
    header, body = table[0], table[2:]
    rows = []
    for cells in body:
        if len(cells) != len(header):
            raise ValueError(f"results table row has {len(cells)} cells, the header {len(header)}: {cells}")
        named = dict(zip(header, cells, strict=True))
        link = _LINK.search(cells[-1])
        source = None
        if link:
            label = link.group("label")
            view = label.split(":", 1)[1].strip() if ":" in label else "main"
            source = Source(link.group("path"), view)
        rows.append(Row(named, source))
    return rows


def load_source(root: Path, source: Source) -> Doc:
    """A stored result's JSON, or a policy file's metadata."""
    path = root / source.path
    if path.suffix == ".npz":
        from mav_sat.policy import load_policy

        return load_policy(path).metadata()
    loaded: Doc = json.loads(path.read_text(encoding="utf-8"))
    return loaded


def source_commit(doc: Doc) -> tuple[str, bool]:
    """``(sha, dirty)`` of a stored result or policy: the provenance block's, or the older
    ``"<sha>+dirty"`` form of ``table1.json``, scaling and the policies."""
    commit = str(doc.get("commit", "unknown"))
    dirty = bool(doc.get("dirty", False)) or commit.endswith("+dirty") or commit == "unknown"
    return commit.removesuffix("+dirty"), dirty


# -- the cells -----------------------------------------------------------------------------
def _policy(doc: Doc) -> str:
    return f"F = {doc['evaluation']['mean_f']:.2f}"


def _table1(doc: Doc) -> str:
    by = {(r["agents"], r["method"]): r["mean_f"] for r in doc["rows"]}
    ns = sorted({n for n, _ in by})
    return "; ".join(f"N={n}: " + ", ".join(f"{m} {by[(n, m)]:.2f}" for m in ("G", "D", "P1")) for n in ns)


def _table1_timing(doc: Doc) -> str:
    t = doc["timing"]
    return (f"{t['wall_s']:.0f} s wall, {t['driver_and_local_workers_cpu_s']:.0f} s CPU "
            f"(load {t['load_avg_1min_start']:.1f} at start)")


def _load(doc: Doc) -> str:
    return f"load {doc['host']['load_avg_start'][0]:.1f}"


def _train(doc: Doc) -> str:
    f = doc["figures"]
    return (f"{f['kernel_agent_steps_per_cpu_s'] / 1e6:.2f} M agent-steps/s per core "
            f"({f['ratio_kernel_to_reference']:,.0f}x the plain reference, same run)")


def _optimal_dp(doc: Doc) -> str:
    f = doc["figures"]
    return (f"{f['dp_n2']['p1_mean_f']:.2f} (N=2), {f['dp_n4']['p1_mean_f']:.2f} (N=4); "
            f"{f['dp_n4']['cpu_s']:.2f} s CPU for N=4")


def _optimal_milp(doc: Doc) -> str:
    f = doc["figures"]
    w, c = f["milp_warm_n4"], f["milp_cold_n4"]
    return (f"median {w['median_s'] * 1e3:.0f} ms per episode with the DP incumbent, {c['median_s'] * 1e3:.0f} ms "
            f"cold (N=4; {w['median_to_dp']:.0f}x / {c['median_to_dp']:.0f}x the DP); {_load(doc)}")


def _mission(i: int) -> Callable[[Doc], str]:
    def cell(doc: Doc) -> str:
        c = doc["figures"]["checks"][i]
        parts = [f"{c['ratio'] * 100:.1f} % of the simulator's F ({c['sitl_mean_f']:.2f} / {c['sim_mean_f']:.2f})"]
        if "outside_area_samples" in c:
            parts.append(f"{c['outside_area_samples']} vehicle positions outside the area")
        if "handler_exceptions" in c:
            parts.append(f"{c['handler_exceptions']} sitl handler exceptions")
        text = ", ".join(parts)
        flown = f"; {c['episodes_flown']} episodes flown" if "episodes_flown" in c else ""
        return text + flown + ("" if c.get("passed", True) else "; check FAILED")

    return cell


def _latency(doc: Doc) -> str:
    f = doc["figures"]
    w, c, t, late = f["designed_wait_ms"], f["compute"], f["tick_cpu"], f["late"]
    return (f"decision {c['p50_ms']:.2f} ms p50, {c['p99_ms']:.2f} ms p99 wall; the tick that decides "
            f"{t['p50_ms']:.2f} / {t['p99_ms']:.2f} ms CPU p50 / p99 ({f['tick_cpu_over_other_p50']:.1f}x a tick "
            f"without a decision, same run); setpoint out {late['p50_ms']:.0f} / {late['p99_ms']:.0f} ms after "
            f"t_k (autopilot time, bounds {w['scan']:.0f} / {w['reports']:.0f} ms); one controller on the fake "
            f"sitl, {f['setpoints_received']} setpoints received; {_load(doc)}")


def _sitl(doc: Doc) -> str:
    f = doc["figures"]
    return (f"x{f['speedup_achieved']:.1f} achieved at x{f['speedup_requested']:g} requested "
            f"({f['sim_s_per_cpu_s']:.0f} simulated s per sitl CPU s); {_load(doc)}")


def _sweep(doc: Doc) -> str:
    f = doc["figures"]
    return (f"{f['speedup_pool_to_one']:.2f}x on {f['workers']} workers ({f['one_process_wall_s']:.0f} s -> "
            f"{f['pool_wall_s']:.0f} s wall, {doc['config']['tasks']} tasks); {_load(doc)}")


def _decision(doc: Doc) -> str:
    f = doc["figures"]
    return (f"CPU p50 {f['cpu']['p50_us'] / 1e3:.2f} ms, p99 {f['cpu']['p99_us'] / 1e3:.2f} ms (tracker "
            f"{f['tracker']['p50_us'] / 1e3:.2f}, decide {f['decide']['p50_us'] / 1e3:.2f} ms p50); {_load(doc)}")


#: ``(file stem, view) -> formatter`` of the "measured" cell.
VIEWS: dict[tuple[str, str], Callable[[Doc], str]] = {
    ("n4_d", "main"): _policy,
    ("n2_d", "main"): _policy,
    ("table1", "main"): _table1,
    ("table1", "timing"): _table1_timing,
    ("bench_train", "main"): _train,
    ("bench_optimal", "dp"): _optimal_dp,
    ("bench_optimal", "milp"): _optimal_milp,
    ("mission_check", "no faults"): _mission(0),
    ("mission_check", "faults"): _mission(1),
    ("bench_latency", "main"): _latency,
    ("bench_sitl", "main"): _sitl,
    ("bench_sweep", "main"): _sweep,
    ("bench_decision", "main"): _decision,
}


# -- the verdicts: one "met" / "missed" per target of the row's "target" cell, in its order ---
def _met(ok: bool) -> str:
    return "met" if ok else "**missed**"


def _policy_verdict(paper_mean: float, our_aim: float) -> Callable[[Doc], str]:
    def verdict(doc: Doc) -> str:
        f = doc["evaluation"]["mean_f"]
        return f"{_met(f >= paper_mean)}; {_met(f >= our_aim)}"

    return verdict


def _table1_verdict(doc: Doc) -> str:
    c = doc["checks"]
    return f"{_met(all(c['d_above_g'].values()))}; {_met(all(c['within_paper_spread_or_better'].values()))}"


def _dp_verdict(doc: Doc) -> str:
    f = doc["figures"]
    near = abs(f["dp_n2"]["p1_mean_f"] - 46.67) <= 0.3 and abs(f["dp_n4"]["p1_mean_f"] - 46.65) <= 0.3
    return f"{_met(near)}; {_met(f['dp_n4']['cpu_s'] <= 10.0)}"


#: ``(file stem, view) -> verdict`` of the "met" cell; the thresholds are the "target" cell's.
VERDICTS: dict[tuple[str, str], Callable[[Doc], str]] = {
    ("n4_d", "main"): _policy_verdict(44.20, 45.0),
    ("n2_d", "main"): _policy_verdict(33.96, 36.0),
    ("table1", "main"): _table1_verdict,
    ("table1", "timing"): lambda d: _met(d["timing"]["wall_s"] <= 600.0),
    ("bench_train", "main"): lambda d: _met(d["figures"]["target_met"]),
    ("bench_optimal", "dp"): _dp_verdict,
    ("bench_optimal", "milp"): lambda d: _met(d["figures"]["milp_warm_n4"]["median_s"] <= 0.13),
    ("mission_check", "no faults"): lambda d: _met(d["figures"]["checks"][0]["passed"]),
    ("mission_check", "faults"): lambda d: _met(d["figures"]["checks"][1]["passed"]),
    ("bench_latency", "main"): lambda d: _met(d["figures"]["target_met"]),
    ("bench_sitl", "main"): lambda d: _met(d["figures"]["speedup_achieved"] >= d["figures"]["speedup_requested"]),
    ("bench_sweep", "main"): lambda d: _met(d["figures"]["speedup_pool_to_one"] >= 0.8 * d["figures"]["workers"]),
    ("bench_decision", "main"): lambda d: _met(d["figures"]["target_met"]),
}


def verdict_text(source: Source, doc: Doc) -> str:
    """The "met" cell for ``source``: "met" or "**missed**" per target of the row.

    Raises:
        KeyError: no verdict for the source's ``(name, view)``.
    """
    try:
        fn = VERDICTS[(source.name, source.view)]
    except KeyError:
        raise KeyError(f"no README verdict for {source.path} [{source.view}]") from None
    return fn(doc)


def measured_text(source: Source, doc: Doc) -> str:
    """The "measured" cell for ``source``, made from its file's content ``doc``.

    Raises:
        KeyError: no formatter for the source's ``(name, view)``.
    """
    try:
        fmt = VIEWS[(source.name, source.view)]
    except KeyError:
        raise KeyError(f"no README view {source.view!r} for {source.path}; known: "
                       f"{sorted(v for n, v in VIEWS if n == source.name)}") from None
    return fmt(doc)


def rewrite_measured(readme: str, root: Path) -> str:
    """``readme`` with the "measured" (and "met") cell of every row that cites a source made from
    that source."""
    m = re.search(r"^## Results\s*$", readme, flags=re.M)
    if not m:
        raise ValueError("README has no '## Results' section")
    head, rest = readme[:m.end()], readme[m.end():]
    lines = rest.split("\n")
    header: list[str] | None = None
    for i, line in enumerate(lines):
        if not line.startswith("|"):
            if header is not None:
                break
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if header is None:
            header = cells
            continue
        link = _LINK.search(cells[-1])
        if not link or "measured" not in header:
            continue
        label = link.group("label")
        source = Source(link.group("path"), label.split(":", 1)[1].strip() if ":" in label else "main")
        doc = load_source(root, source)
        cells[header.index("measured")] = measured_text(source, doc)
        if "met" in header:
            cells[header.index("met")] = verdict_text(source, doc)
        lines[i] = "| " + " | ".join(cells) + " |"
    return head + "\n".join(lines)
