"""Cost of the controller's rerun decision hook (``mav_sat.viz.Recorder.log_decision``), p50 / p99.

One hook as a recording controller calls it at every decision: the setpoint arrow, the
Q-value bar chart, the action scalar, two tracks with their 95 % covariance ellipses and the
decision's text line, written to a ``.rrd`` file in a temporary folder (``--save`` keeps it).
Wall clock ``perf_counter``, GC on. A decision period is 1 s (0.1 s for the 10 Hz preset): the
hook should stay far below it. Speed is measured here, not asserted in tests/ (a busy host would
fail such a test).

    python tools/bench_decision_hook.py [--decisions 2000] [--save FILE.rrd] [--json]
                                        [--results DIR] [--allow-dirty]

Writes results/bench_decision_hook.json and .md (mav_sat.experiments.harness.provenance: command,
commit, host load and cores beside the figures).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.viz import RecordingOptions, start

ROOT = Path(__file__).resolve().parents[2]


def run(decisions: int, save: Path) -> dict[str, object]:
    """Time ``decisions`` hooks after one warm-up hook; the figures in milliseconds."""
    rec = start(RecordingOptions(save_path=save))
    if rec is None:
        raise RuntimeError("no recorder: rerun is not installed (pip install -e '.[viz]')")
    q = np.linspace(-1, 1, 9)
    tracks = [(1, [10.0, 20.0], np.diag([0.5, 0.2])), (2, [30.0, 5.0], np.eye(2))]
    times_s = []
    cpu0 = time.thread_time()
    with rec:
        rec.log_decision(0, 0.0, 0, [25, 25], "+x1", q, [26, 25], tracks=tracks, action_index=1)
        for k in range(1, decisions + 1):
            t0 = time.perf_counter()
            rec.log_decision(0, float(k), k, [25, 25], "+x1", q, [26, 25], tracks=tracks, action_index=1, k=k)
            times_s.append(time.perf_counter() - t0)
    cpu_s = time.thread_time() - cpu0
    ms = np.asarray(times_s) * 1e3
    return {"decisions": decisions, "p50_ms": round(float(np.percentile(ms, 50)), 4),
            "p99_ms": round(float(np.percentile(ms, 99)), 4), "max_ms": round(float(ms.max()), 4),
            "cpu_ms_per_hook": round(cpu_s * 1e3 / (decisions + 1), 4)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="cost of the rerun decision hook (Recorder.log_decision)",
                                 formatter_class=HelpFormatter)
    ap.add_argument("--decisions", type=int, default=2000, help="hooks timed")
    ap.add_argument("--save", type=Path, default=None, help="keep the recording here (default: a temporary file)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    provenance.add_result_options(ap)
    a = ap.parse_args(argv)
    if a.decisions < 1:
        ap.error(f"--decisions must be >= 1, got {a.decisions}")
    bench = provenance.start_cli("bench_decision_hook", a, argv)
    with tempfile.TemporaryDirectory(prefix="mav_sat_bench_hook_") as tmp:
        res = run(a.decisions, a.save or Path(tmp) / "bench.rrd")
    line = (f"decision hook over {res['decisions']} decisions: p50 {res['p50_ms']} ms, p99 {res['p99_ms']} ms, "
            f"max {res['max_ms']} ms (wall); CPU {res['cpu_ms_per_hook']} ms per hook "
            f"(load {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores)")
    path = provenance.write_result(bench, res, [line], a.results, {"decisions": a.decisions})
    print(json.dumps(res) if a.json else line)
    print(f"-> {path}", file=sys.stderr if a.json else sys.stdout)
    return 0

