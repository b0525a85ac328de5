"""Lateness where it happens: per decision, per setpoint, per loop pause.

Three measurements, kept by one controller and reported in its summary (``timing``) and its
recording:

* :class:`DecisionTimes`, per decision ``k``: how late the controller first looked at it
  against its scheduled time ``t_k`` (``start_late_s``: the loop came round after ``t_k``),
  how long it then waited for the ranging scan of ``t_k`` (``scan_wait_s``) and for the peers'
  reports (``peer_wait_s``), all in autopilot seconds (the episode's clock), and how long the
  decision computed (``compute_ms``, wall, ``time.perf_counter``). ``late_s`` is the sum: the
  decision's setpoint went out ``late_s`` after ``t_k``.
* :class:`SetpointGaps`: the largest wall-time gap between two setpoints as sent
  (``time.monotonic()`` at each send, while the stream is enabled), and how many gaps reached
  0.5 s and 1 s (PX4's COM_OF_LOSS_T default).
* :class:`LoopPauses`: each pause between two loop iterations split into the CPU this thread
  used, the time it was runnable but not running (waiting for a core: a starved host), and
  the rest (blocked or sleeping: a wait of its own), read from Linux's
  ``/proc/self/schedstat`` (the main thread's run time and run-queue wait, ns); without it
  (another OS) only the CPU time (``time.thread_time``) is split off. The largest setpoint
  gap is split the same way.

Standard library only (numpy-free, so the tests can drive it with made-up clocks).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

__all__ = ["DecisionTimes", "LoopPauses", "SetpointGaps", "percentile", "read_schedstat"]

#: Gaps between setpoints at least this long (wall s) are counted (``gaps_over_0_5s``) ...
GAP_WARN_S = 0.5
#: ... and these too (``gaps_over_1s``): PX4's COM_OF_LOSS_T default.
GAP_LOSS_S = 1.0
#: The slowest loop pauses kept in the summary, with their split.
WORST_PAUSES_KEPT = 5
_SCHEDSTAT = "/proc/self/schedstat"  # the main thread's (the process leader's), from any thread


def percentile(values: list[float], q: float) -> float | None:
    """The ``q``-th percentile (0..100, linear interpolation as numpy's default), None if empty."""
    if not values:
        return None
    v = sorted(values)
    pos = (len(v) - 1) * q / 100.0
    lo = int(math.floor(pos))
    hi = min(lo + 1, len(v) - 1)
    return v[lo] + (v[hi] - v[lo]) * (pos - lo)


def read_schedstat(path: str = _SCHEDSTAT) -> tuple[float, float] | None:
    """The main thread's ``(cpu_s, runqueue_wait_s)`` since it started, or None where Linux's
    schedstat is not there (or not readable)."""
    try:
        with open(path, "rb") as fh:
            parts = fh.read().split()
        return int(parts[0]) / 1e9, int(parts[1]) / 1e9
    except (OSError, ValueError, IndexError):
        return None


def _stats(values: list[float], digits: int = 3) -> dict[str, Any]:
    def r(x: float | None) -> float | None:
        return None if x is None else round(x, digits)

    return {"p50": r(percentile(values, 50)), "p99": r(percentile(values, 99)),
            "max": r(max(values) if values else None), "n": len(values)}


@dataclass
class _Pending:
    """The decision under way: autopilot times (s) of its milestones (None: not yet)."""

    key: int
    t_k: float
    seen_s: float
    scan_done_s: float | None = None


@dataclass
class DecisionTimes:
    """Per decision: start lateness, scan wait, peer wait, compute time (module docstring).

    The protocol calls :meth:`looked` each time it looks at a due decision (``now >= t_k``),
    :meth:`scan_done` once the scan is in (or its wait ran out), and :meth:`decided` when the
    decision's setpoint went out. Each call is idempotent for its decision.
    """

    rows: list[dict[str, Any]] = field(default_factory=list)
    _cur: _Pending | None = None

    def looked(self, key: int, t_k: float, now_s: float) -> None:
        if self._cur is None or self._cur.key != key:
            self._cur = _Pending(key, t_k, now_s)

    def scan_done(self, key: int, now_s: float) -> None:
        if self._cur is not None and self._cur.key == key and self._cur.scan_done_s is None:
            self._cur.scan_done_s = now_s

    def decided(self, key: int, t_k: float, now_s: float, compute_s: float) -> dict[str, Any]:
        """The decision ``key`` (``episode * 1000 + k``) went out at autopilot time ``now_s``;
        returns its row (also kept in :attr:`rows`)."""
        cur = self._cur if self._cur is not None and self._cur.key == key else _Pending(key, t_k, now_s)
        scan_done = cur.scan_done_s if cur.scan_done_s is not None else cur.seen_s
        row = {"episode": key // 1000, "k": key % 1000, "t_k": round(t_k, 4),
               "start_late_s": round(max(0.0, cur.seen_s - t_k), 4),
               "scan_wait_s": round(max(0.0, scan_done - cur.seen_s), 4),
               "peer_wait_s": round(max(0.0, now_s - scan_done), 4),
               "late_s": round(max(0.0, now_s - t_k), 4),
               "compute_ms": round(compute_s * 1000.0, 3)}
        self.rows.append(row)
        self._cur = None
        return row

    def summary(self) -> dict[str, Any]:
        def col(name: str) -> list[float]:
            return [float(r[name]) for r in self.rows]

        out: dict[str, Any] = {name: _stats(col(name), 4 if name != "compute_ms" else 3)
                               for name in ("start_late_s", "scan_wait_s", "peer_wait_s", "late_s", "compute_ms")}
        out["rows"] = list(self.rows)
        return out


class SetpointGaps:
    """The wall-time gaps between setpoints as sent (module docstring).

    Args:
        clock: wall clock (s), ``time.monotonic`` unless a test gives its own.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 sched: Callable[[], tuple[float, float] | None] | None = None) -> None:
        self.clock = clock
        self.sched = sched if sched is not None else _default_sched()
        self._last_sched: tuple[float, float] | None = None
        self.max_gap_split: dict[str, float | None] = {}
        self.last_s: float | None = None
        self.last_where = ""
        self.max_gap_s = 0.0
        self.max_gap_where = ""
        self.over_warn = 0
        self.over_loss = 0
        self.n = 0

    def sent(self, where: str = "") -> float | None:
        """A setpoint went out now (``where``: e.g. the phase and decision); returns the gap
        since the one before (s), None for the first of a stream."""
        now, st = self.clock(), self.sched()
        last, self.last_s = self.last_s, now
        last_st, self._last_sched = self._last_sched, st
        before, self.last_where = self.last_where, where
        self.n += 1
        if last is None:
            return None
        gap = now - last
        if gap > self.max_gap_s:
            self.max_gap_s, self.max_gap_where = gap, f"{before} -> {where}" if before != where else where
            self.max_gap_split = _split(gap, last_st, st)
        self.over_warn += gap >= GAP_WARN_S
        self.over_loss += gap >= GAP_LOSS_S
        return gap

    def restart(self) -> None:
        """The stream stopped (commanding ended, or handed to the autopilot): the next send
        starts a new stream, not a gap."""
        self.last_s = None

    def summary(self) -> dict[str, Any]:
        return {"setpoint_gap_max_s": round(self.max_gap_s, 4), "setpoint_gap_max_where": self.max_gap_where,
                "setpoint_gap_max_split": self.max_gap_split,
                "setpoint_gaps_over_0_5s": self.over_warn, "setpoint_gaps_over_1s": self.over_loss}


def _default_sched() -> Callable[[], tuple[float, float] | None]:
    """This thread's ``(cpu_s, runqueue_wait_s)``: schedstat, or the CPU time alone (NaN wait)."""
    return read_schedstat if read_schedstat() is not None else (lambda: (time.thread_time(), math.nan))


def _split(pause_wall_s: float, a: tuple[float, float] | None,
           b: tuple[float, float] | None) -> dict[str, float | None]:
    """A pause of ``pause_wall_s`` between the schedstat readings ``a`` and ``b``: the CPU this thread
    used in it, the time it waited for a core, and the rest (blocked or sleeping)."""
    if a is None or b is None:
        return {"cpu_s": None, "runqueue_s": None, "other_s": None}
    cpu, rq = b[0] - a[0], b[1] - a[1]
    rq_known = not math.isnan(rq)
    return {"cpu_s": round(cpu, 4), "runqueue_s": round(rq, 4) if rq_known else None,
            "other_s": round(pause_wall_s - cpu - (rq if rq_known else 0.0), 4)}


class LoopPauses:
    """Pauses between loop iterations, split into CPU, run-queue wait and the rest (docstring).

    Args:
        clock: wall clock (s).
        sched: ``() -> (cpu_s, runqueue_wait_s) | None`` of this thread (:func:`read_schedstat`).
        warn_s: pauses at least this long are kept (the worst ``WORST_PAUSES_KEPT``) and counted.
    """

    def __init__(self, clock: Callable[[], float] = time.monotonic,
                 sched: Callable[[], tuple[float, float] | None] | None = None, warn_s: float = GAP_WARN_S) -> None:
        self.clock = clock
        self.sched = sched if sched is not None else _default_sched()
        self.warn_s = warn_s
        self._last: tuple[float, tuple[float, float] | None] | None = None
        self.worst: list[dict[str, Any]] = []
        self.n_long = 0
        self.cpu_s = 0.0
        self.runqueue_s = 0.0
        self.wall_s = 0.0

    def tick(self, where: str = "") -> dict[str, Any] | None:
        """A loop iteration starts now; returns the pause since the last one when it was at
        least ``warn_s`` (``wall_s``, ``cpu_s``, ``runqueue_s``, ``other_s``, ``where``: what
        the iteration before it did), else None."""
        now, st = self.clock(), self.sched()
        last, self._last = self._last, (now, st)
        if last is None:
            return None
        pause_wall_s = now - last[0]
        cpu = rq = math.nan
        if st is not None and last[1] is not None:
            cpu, rq = st[0] - last[1][0], st[1] - last[1][1]
            self.cpu_s += cpu
            if not math.isnan(rq):
                self.runqueue_s += rq
        self.wall_s += pause_wall_s
        if pause_wall_s < self.warn_s:
            return None
        self.n_long += 1
        rec = {"wall_s": round(pause_wall_s, 4), **_split(pause_wall_s, last[1], st), "where": where}
        self.worst.append(rec)
        self.worst.sort(key=lambda r: -r["wall_s"])
        del self.worst[WORST_PAUSES_KEPT:]
        return rec

    def summary(self) -> dict[str, Any]:
        return {"loop_pauses_over_0_5s": self.n_long, "loop_pauses_worst": self.worst,
                "loop_cpu_s": round(self.cpu_s, 3), "loop_runqueue_wait_s": round(self.runqueue_s, 3),
                "loop_wall_s": round(self.wall_s, 3), "process_cpu_s": round(process_cpu_s(), 3)}


def process_cpu_s() -> float:
    """CPU time (user + system, s) of this process so far, every thread included."""
    t = os.times()
    return t.user + t.system
