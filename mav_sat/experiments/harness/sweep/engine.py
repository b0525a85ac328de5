"""Independent tasks run on a backend, with atomic result files, resume and retries.

A :class:`Task` is a key (its place under the sweep directory), a module-level function and a
JSON payload that is the task's whole identity (configs, seeds). The function runs in a worker
(a local process or a Ray worker) and returns a :class:`TaskOutput`: JSON metrics and named
files as bytes. The *driver* writes them, so workers never need the driver's filesystem (a
remote Ray node has its own)::

    DIR/<key>.<name>     each file, written atomically first
    DIR/<key>.json       then the result: payload, metrics, sha256 of every file

The result JSON is the commit marker: a task is finished when its JSON exists, parses, has
the same payload and code version (:attr:`Task.code_version`) and every file it lists has the
recorded sha256. :func:`run_tasks` skips finished tasks (resume), re-runs unreadable ones and
ones made by another code version, refuses a result made with another payload
(another sweep in the same directory), retries a failed task ``retries`` times, and reports
every task that still fails (log, ``DIR/failed.json``, :attr:`SweepReport.failed`) instead of
losing it.

The engine knows nothing of training: :mod:`mav_sat.experiments.harness.sweep.grid` defines the tasks.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import hashlib
import json
import logging
import math
import os
import socket
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Protocol

from mav_sat._util.fileio import atomic_write_bytes, atomic_write_text
from mav_sat.errors import UserError

log = logging.getLogger(__name__)
RESULT_VERSION = 1


@dataclass
class TaskOutput:
    """What a task returns: JSON-able ``metrics`` and ``files`` (name -> bytes) to store."""

    metrics: dict[str, Any]
    files: dict[str, bytes] = field(default_factory=dict)


TaskFn = Callable[[dict[str, Any]], TaskOutput]


@dataclass(frozen=True)
class Task:
    """One unit of work.

    Attributes:
        key: Relative path stem of the task's files under the sweep directory, e.g.
            ``"train/N4_D/run003"``; unique within a sweep.
        fn: Module-level function ``fn(payload) -> TaskOutput`` (pickled by reference).
        payload: JSON-able arguments; the task's identity for resume.
        cost: Relative expected run time; larger tasks are submitted first.
        code_version: Which code computes the result (see
            :mod:`mav_sat.experiments.harness.sweep.codeversion`); a stored result of another code
            version is run again, never reused.
    """

    key: str
    fn: TaskFn
    payload: dict[str, Any]
    cost: float = 1.0
    code_version: str = ""


class SweepMismatchError(UserError, ValueError):
    """A result file in the sweep directory belongs to a different task definition."""


class Backend(Protocol):
    """Where tasks run: ``submit`` returns a ``concurrent.futures.Future`` of
    :func:`execute`'s result. Used as a context manager around a sweep."""

    name: str

    def __enter__(self) -> Backend: ...

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None: ...

    def submit(self, fn: TaskFn, payload: dict[str, Any]) -> cf.Future[dict[str, Any]]: ...

    def restart(self) -> None: ...


def execute(fn: TaskFn, payload: dict[str, Any]) -> dict[str, Any]:
    """Run one task in a worker and time it (wall and this process's CPU)."""
    start_wall_s, start_cpu_s = time.perf_counter(), time.process_time()
    out = fn(payload)
    if not isinstance(out, TaskOutput):
        raise TypeError(f"task function {fn.__module__}.{fn.__qualname__} returned "
                        f"{type(out).__name__}, expected TaskOutput")
    return {"output": out, "wall_s": time.perf_counter() - start_wall_s, "cpu_s": time.process_time() - start_cpu_s,
            "host": socket.gethostname(), "pid": os.getpid()}


# -- result files ------------------------------------------------------------------------
def result_path(out_dir: Path, key: str) -> Path:
    return out_dir / f"{key}.json"


def file_path(out_dir: Path, key: str, name: str) -> Path:
    return out_dir / f"{key}.{name}"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _jsonable(obj: Any) -> Any:
    """Payloads and metrics as they read back from JSON (tuples become lists, NaN -> None)."""
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj


def write_result(out_dir: Path, task: Task, done: dict[str, Any], attempts: int, backend: str) -> dict[str, Any]:
    """Store a finished task: its files first, then the result JSON (the commit marker)."""
    output: TaskOutput = done["output"]
    files = {}
    for name, data in output.files.items():
        p = file_path(out_dir, task.key, name)
        atomic_write_bytes(p, data)
        files[name] = {"path": p.name, "sha256": _sha256(data), "bytes": len(data)}
    result = {
        "result_version": RESULT_VERSION, "key": task.key, "code_version": task.code_version,
        "payload": _jsonable(task.payload),
        "metrics": _jsonable(output.metrics), "files": files,
        "run": {"wall_s": round(done["wall_s"], 3), "cpu_s": round(done["cpu_s"], 3),
                "host": done["host"], "pid": done["pid"], "attempts": attempts, "backend": backend,
                "finished_utc": datetime.now(timezone.utc).isoformat(timespec="seconds")},
    }
    atomic_write_text(result_path(out_dir, task.key), json.dumps(result, allow_nan=False) + "\n")
    return result


def read_result(out_dir: Path, task: Task) -> dict[str, Any] | None:
    """The task's stored result if it is complete and valid, else None (re-run it).

    Raises:
        SweepMismatchError: the stored result was made with a different payload.
    """
    p = result_path(out_dir, task.key)
    if not p.is_file():
        return None
    try:
        result = json.loads(p.read_text(encoding="utf-8"))
        if not isinstance(result, dict) or result.get("result_version") != RESULT_VERSION:
            raise ValueError(f"result_version is not {RESULT_VERSION}")
        payload = result["payload"]
    except (OSError, ValueError, KeyError) as exc:
        log.warning("%s is unreadable (%s); task %s runs again", p, exc, task.key)
        return None
    want = _jsonable(task.payload)
    if payload != want:
        diff = sorted(k for k in set(want) | set(payload) if want.get(k) != payload.get(k))
        raise SweepMismatchError(
            f"{p} was made by a different sweep (payload differs in {diff}); use another output "
            f"directory, or delete {p} to recompute it")
    if result.get("code_version", "") != task.code_version:
        log.warning("%s was made by code version %r, this is %r; task %s runs again",
                    p, result.get("code_version", ""), task.code_version, task.key)
        return None
    for name, info in result.get("files", {}).items():
        fp = file_path(out_dir, task.key, name)
        try:
            ok = _sha256(fp.read_bytes()) == info["sha256"]
        except OSError:
            ok = False
        if not ok:
            log.warning("%s is missing or does not match its sha256 in %s; task %s runs again",
                        fp, p.name, task.key)
            return None
    return result


# -- the driver ----------------------------------------------------------------------------
@dataclass
class SweepReport:
    """What :func:`run_tasks` did.

    Attributes:
        results: Every finished task's result (skipped and newly run), by key.
        ran: Keys run by this call.
        skipped: Keys already finished before this call.
        failed: Keys that failed every attempt, with their last error.
        wall_s: Wall time of this call (s).
        task_cpu_s: CPU time the tasks run by this call spent in their workers (s).
    """

    results: dict[str, dict[str, Any]]
    ran: list[str]
    skipped: list[str]
    failed: dict[str, str]
    wall_s: float
    task_cpu_s: float

    @property
    def ok(self) -> bool:
        return not self.failed


def _error_text(exc: BaseException) -> str:
    """The worker's traceback (carried as the cause by ProcessPoolExecutor; inside the message
    for Ray) and the error line. The driver's own frames say nothing, and a pool's breakage is
    one exception object raised by many futures, whose traceback grows with every raise."""
    cause = exc.__cause__
    head = f"{str(cause).strip()}\n" if cause is not None and type(cause).__name__ == "_RemoteTraceback" else ""
    return head + "".join(traceback.format_exception_only(type(exc), exc)).rstrip()


def run_tasks(
    tasks: Sequence[Task],
    out_dir: Path,
    backend: Backend,
    retries: int = 2,
    progress: bool = True,
    desc: str = "sweep",
    on_result: Callable[[Task, dict[str, Any]], None] | None = None,
    manifest: dict[str, Any] | None = None,
) -> SweepReport:
    """Run every unfinished task of ``tasks`` on ``backend``, storing results under ``out_dir``.

    Args:
        retries: How many times a failed task is submitted again before it is reported failed.
        progress: tqdm bar on stderr (tasks done / total).
        on_result: Called in the driver after each new result is stored.
        manifest: Written to ``out_dir/sweep.json`` once the stored results are known to fit.
    """
    start_wall_s = time.perf_counter()
    out_dir = Path(out_dir)
    keys = [t.key for t in tasks]
    if len(set(keys)) != len(keys):
        dup = sorted({k for k in keys if keys.count(k) > 1})
        raise ValueError(f"task keys must be unique, repeated: {dup}")
    if retries < 0:
        raise ValueError(f"retries must be >= 0, got {retries}")
    results: dict[str, dict[str, Any]] = {}
    todo: list[Task] = []
    for t in tasks:
        r = read_result(out_dir, t)
        if r is None:
            todo.append(t)
        else:
            results[t.key] = r
    skipped = list(results)
    if manifest is not None:
        atomic_write_text(out_dir / "sweep.json", json.dumps(manifest, indent=1) + "\n")
    todo.sort(key=lambda t: -t.cost)  # stable: longest first balances the pool's tail
    ran: list[str] = []
    failed: dict[str, str] = {}
    cpu = 0.0
    bar = _progress_bar(len(tasks), len(skipped), desc) if progress else None
    if skipped:
        log.info("%d of %d tasks already finished in %s; running the other %d",
                 len(skipped), len(tasks), out_dir, len(todo))
    failed_file = out_dir / "failed.json"
    try:
        with backend if todo else contextlib.nullcontext():
            in_flight: dict[cf.Future[dict[str, Any]], tuple[Task, int]] = {}

            def submit(task: Task, attempt: int) -> None:
                in_flight[backend.submit(task.fn, task.payload)] = (task, attempt)

            for t in todo:
                submit(t, 1)
            while in_flight:
                done, _ = cf.wait(list(in_flight), return_when=cf.FIRST_COMPLETED)
                again: list[tuple[Task, int]] = []
                broken = False
                for fut in done:
                    task, attempt = in_flight.pop(fut)
                    try:
                        res = fut.result()
                    except Exception as exc:  # a task's failure is data: report it, retry it
                        broken = broken or type(exc).__name__ == "BrokenProcessPool"
                        if attempt <= retries:
                            log.warning("task %s failed (attempt %d of %d), retrying:\n%s",
                                        task.key, attempt, retries + 1, _error_text(exc))
                            again.append((task, attempt + 1))
                        else:
                            log.error("task %s failed %d time(s), giving up:\n%s",
                                      task.key, attempt, _error_text(exc))
                            failed[task.key] = f"{type(exc).__name__}: {exc}"
                        continue
                    results[task.key] = write_result(out_dir, task, res, attempt, backend.name)
                    ran.append(task.key)
                    cpu += res["cpu_s"]
                    if on_result is not None:
                        on_result(task, results[task.key])
                    if bar is not None:
                        bar.update(1)
                        bar.set_postfix_str(_postfix(task, results[task.key]), refresh=True)
                if broken:
                    # a worker died and took the pool with it: every task still in flight is lost
                    # too (which one crashed is unknown, so each counts an attempt)
                    for fut, (task, attempt) in list(in_flight.items()):
                        fut.cancel()
                        again.append((task, attempt + 1))
                    in_flight.clear()
                    backend.restart()
                    log.warning("the worker pool broke; restarted it")
                for task, attempt in again:
                    if attempt > retries + 1:
                        failed[task.key] = "worker pool broke (a worker died) on every attempt"
                    else:
                        submit(task, attempt)
    finally:
        if bar is not None:
            bar.close()
    if failed:
        atomic_write_text(failed_file, json.dumps(failed, indent=1) + "\n")
        log.error("%d task(s) failed after %d attempt(s) each: %s (see %s)", len(failed), retries + 1,
                  ", ".join(sorted(failed)), failed_file)
    elif failed_file.exists():
        failed_file.unlink()
    return SweepReport(results=results, ran=ran, skipped=skipped, failed=failed,
                       wall_s=time.perf_counter() - start_wall_s, task_cpu_s=cpu)



def _postfix(task: Task, result: dict[str, Any]) -> str:
    m = result.get("metrics", {})
    f = m.get("mean_f")
    return task.key + (f" F={f:.2f}" if isinstance(f, (int, float)) else "")


def _progress_bar(total: int, initial: int, desc: str) -> Any:
    try:
        from tqdm import tqdm
    except ImportError:  # tqdm is in the train extra; without it, no bar
        return None
    return tqdm(total=total, initial=initial, desc=desc, unit="task", file=sys.stderr, dynamic_ncols=True)
