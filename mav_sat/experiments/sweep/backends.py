"""Where sweep tasks run: a local process pool, or a Ray cluster.

Both run the same function (:func:`mav_sat.experiments.sweep.engine.execute`) on the same payloads, and
both hand back ``concurrent.futures.Future`` objects, so the driver loop is one piece of code.
A task's result depends only on its payload (seeds included), never on the backend, the
worker or the order: the same sweep gives the same weights, bit for bit, on either.

* :class:`LocalBackend`: ``ProcessPoolExecutor`` with ``spawn`` workers (fresh interpreters,
  as Ray's are; no state inherited by ``fork``), one per core by default. The compiled
  kernels come from numba's on-disk cache, so a worker pays the compile once per machine.
* :class:`RayBackend`: the optional ``ray`` extra. Connects to ``address`` (``"auto"`` or
  ``"ray://host:10001"``), or starts a local instance when no address is given, and shuts
  down only an instance it started. Each task asks for one CPU. Retries are the driver's
  (``max_retries=0`` here), so a failure is reported the same way on both backends.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import os
from typing import Any

from mav_sat.experiments.sweep.engine import TaskFn, execute

log = logging.getLogger(__name__)
BACKENDS = ("local", "ray")


def default_workers() -> int:
    """Cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class LocalBackend:
    """A process pool over the local cores."""

    name = "local"

    def __init__(self, workers: int | None = None) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers or default_workers()
        self._pool: cf.ProcessPoolExecutor | None = None

    def _start(self) -> None:
        self._pool = cf.ProcessPoolExecutor(max_workers=self.workers,
                                            mp_context=multiprocessing.get_context("spawn"))

    def __enter__(self) -> LocalBackend:
        self._start()
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if self._pool is not None:
            # on an interrupt or error do not wait for queued tasks; finished ones are stored
            self._pool.shutdown(wait=exc_type is None, cancel_futures=True)
            self._pool = None

    def submit(self, fn: TaskFn, payload: dict[str, Any]) -> cf.Future[dict[str, Any]]:
        if self._pool is None:
            raise RuntimeError("LocalBackend.submit outside 'with backend:'")
        return self._pool.submit(execute, fn, payload)

    def restart(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
        self._start()


class RayBackend:
    """Tasks on a Ray cluster (a local one when ``address`` is None)."""

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None) -> None:
        self.address = address
        self.num_cpus = num_cpus
        self._started = False
        self._remote: Any = None

    def __enter__(self) -> RayBackend:
        try:
            import ray
        except ImportError as exc:
            raise ValueError("the ray backend needs Ray: pip install 'mav_sat[ray]'") from exc
        if not ray.is_initialized():
            if self.address is None:
                ray.init(num_cpus=self.num_cpus or default_workers(), include_dashboard=False,
                         logging_level=logging.WARNING)
            else:
                ray.init(address=self.address, logging_level=logging.WARNING)
            self._started = True
        log.info("ray cluster resources: %s", ray.cluster_resources())
        self._remote = ray.remote(num_cpus=1, max_retries=0)(execute)
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if self._started:
            import ray

            ray.shutdown()
            self._started = False

    def submit(self, fn: TaskFn, payload: dict[str, Any]) -> cf.Future[dict[str, Any]]:
        if self._remote is None:
            raise RuntimeError("RayBackend.submit outside 'with backend:'")
        return self._remote.remote(fn, payload).future()

    def restart(self) -> None:  # Ray replaces dead workers itself
        pass


def make_backend(name: str, workers: int | None = None, address: str | None = None) -> LocalBackend | RayBackend:
    """The backend called ``name`` (``"local"`` or ``"ray"``)."""
    if name == "local":
        if address is not None:
            raise ValueError("--address is for the ray backend; drop it or use --backend ray")
        return LocalBackend(workers)
    if name == "ray":
        return RayBackend(address, num_cpus=workers)
    raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
