"""Where sweep tasks run: a local process pool, or a Ray cluster.

Both run the same function (:func:`mav_sat.experiments.harness.sweep.engine.execute`) on the same payloads, and
both hand back ``concurrent.futures.Future`` objects, so the driver loop is one piece of code.
A task's result depends only on its payload (seeds included), never on the backend, the
worker or the order: the same sweep gives the same weights, bit for bit, on either.

* :class:`LocalBackend`: ``ProcessPoolExecutor`` with ``spawn`` workers (fresh interpreters,
  as Ray's are; no state inherited by ``fork``), one per core by default. The compiled
  kernels come from numba's on-disk cache, so a worker pays the compile once per machine.
* :class:`RayBackend`: the optional ``ray`` extra. Connects to ``address`` (``"auto"``,
  ``"HOST:PORT"``, ``"ray://HOST:10001"``), or starts a local instance when no address is
  given, and shuts down only an instance it started. (Ray 2.6x registers a node under the
  host's routable address even when told 127.0.0.1 and listens on every interface; to keep a
  Ray on loopback, run it in a network namespace that has only loopback, as the tests do.) With an address the driver
  ships its mav_sat in the job's runtime environment (``py_modules``): a node needs the
  dependencies (numpy, numba, scipy, highspy, Ray) at the driver's versions, not the package.
  Before any task, one small task per node (:mod:`.nodecheck`) compares the node's Python,
  libraries and mav_sat source with the driver's: a node that cannot import this mav_sat stops
  the sweep with one line saying which node and why; other version differences are one
  warning line. Each task asks for one CPU.

Results travel back: a task returns its policy bytes and metrics to the driver, which alone
writes ``--out`` (:func:`mav_sat.experiments.harness.sweep.engine.write_result`); a worker node on
another machine never needs the driver's disk.

Retries are the engine's, not Ray's (``max_retries=0``): when a node dies (its raylet killed,
the machine lost) every task that ran there, or whose result was still in that node's object
store, fails in the driver with a Ray error; :func:`~mav_sat.experiments.harness.sweep.engine.run_tasks`
submits it again, Ray places it on a live node, and the driver writes it once when it returns.
One retry policy for both backends (``--retries``, counted in each result's ``attempts``),
and a task's result depends only on its payload, so a retried task gives the same weights.
"""

from __future__ import annotations

import concurrent.futures as cf
import logging
import multiprocessing
import multiprocessing.connection
import os
import signal
from typing import Any, Literal, get_args

import mav_sat.experiments.harness.sweep.nodecheck as nodecheck
from mav_sat.errors import UserError
from mav_sat.experiments.harness.sweep.engine import TaskFn, execute

log = logging.getLogger(__name__)
#: Where a sweep's tasks run: worker processes on this machine, or a Ray cluster.
Executor = Literal["local", "ray"]
BACKENDS: tuple[Executor, ...] = get_args(Executor)


class ClusterError(UserError, ValueError):
    """A Ray cluster that cannot run this sweep: no node with CPUs, a node that cannot import
    this mav_sat, or Ray missing. Printed as one line by ``mav-sat``."""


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
                                            mp_context=multiprocessing.get_context("spawn"),
                                            initializer=_ignore_sigint)

    def __enter__(self) -> LocalBackend:
        self._start()
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if self._pool is None:
            return
        pool, self._pool = self._pool, None
        if exc_type is None:
            pool.shutdown(wait=True)
            return
        # an interrupt or an error: stop the tasks in flight too (finished ones are stored, a
        # resume runs the rest). shutdown(wait=False) alone left them running, and the exit of
        # the interpreter then waited for them (a Ctrl-C'd reproduce once hung for minutes).
        stop_workers(pool)

    def submit(self, fn: TaskFn, payload: dict[str, Any]) -> cf.Future[dict[str, Any]]:
        if self._pool is None:
            raise RuntimeError("LocalBackend.submit outside 'with backend:'")
        return self._pool.submit(execute, fn, payload)

    def restart(self) -> None:
        if self._pool is not None:
            stop_workers(self._pool)
        self._start()


def _ignore_sigint() -> None:
    """Workers leave Ctrl-C (SIGINT to the terminal's process group) to the driver, which stops
    them; a worker killed by it mid-task would break the pool instead."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def stop_workers(pool: cf.ProcessPoolExecutor, timeout_s: float = 10.0) -> None:
    """Cancel what is queued, terminate the workers (SIGTERM, then SIGKILL after
    ``timeout_s``) and wait (as long again at most) until every future is done. Python 3.14
    has ``terminate_workers``; before it the processes are only reachable through the pool's
    ``_processes``."""
    procs = list((getattr(pool, "_processes", None) or {}).values())
    manager = getattr(pool, "_executor_manager_thread", None)  # shutdown() forgets it
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        p.terminate()
    # by the process's sentinel: the pool's own thread may reap it first, after which
    # is_alive() cannot tell any more
    for p in procs:
        if not exited(p, timeout_s):
            p.kill()
            exited(p, timeout_s)
    # the pool's thread marks the tasks that were running as failed (their worker died) and
    # ends; until it has, their futures are not done (a loaded CI host saw one not yet done)
    if manager is not None:
        manager.join(timeout_s)


def exited(proc: Any, timeout_s: float) -> bool:
    """Whether a multiprocessing process has ended, waiting at most ``timeout_s``."""
    return bool(multiprocessing.connection.wait([proc.sentinel], timeout_s))


class RayBackend:
    """Tasks on a Ray cluster (a local one when ``address`` is None).

    Args:
        address: A running cluster (``"auto"``, ``"HOST:PORT"`` of the head's GCS, or
            ``"ray://HOST:10001"``); None starts a local instance.
        num_cpus: CPUs of a local instance (None: every core).
        ship_code: With ``address``, send the driver's mav_sat to the cluster in the job's
            runtime environment (``py_modules``), so nodes need only the dependencies. False for
            clusters built from an image that has the package.
        check_timeout_s: How long the first check task on each node may take (it waits for
            the node to set up the runtime environment and start a worker).
    """

    name = "ray"

    def __init__(self, address: str | None = None, num_cpus: int | None = None, ship_code: bool = True,
                 check_timeout_s: float = 300.0) -> None:
        self.address = address
        self.num_cpus = num_cpus
        self.ship_code = ship_code
        self.check_timeout_s = check_timeout_s
        self.nodes: list[dict[str, Any]] = []
        self._started = False
        self._remote: Any = None

    def runtime_env(self) -> dict[str, Any] | None:
        """The job's runtime environment: the driver's mav_sat as a py_module (without bytecode
        and numba caches, which each node builds for itself), or None (nothing shipped)."""
        if self.address is None or not self.ship_code:
            return None
        pkg = nodecheck.package_dir()
        if pkg is None:  # cannot happen while this module runs, but say so if it does
            raise RuntimeError("the driver cannot find its own mav_sat package to ship")
        return {"py_modules": [str(pkg)], "excludes": [f"{d}/" for d in nodecheck.EXCLUDED_DIRS]}

    def __enter__(self) -> RayBackend:
        try:
            import ray
        except ImportError as exc:
            raise ClusterError("the ray backend needs Ray: pip install 'mav_sat[ray]'") from exc
        if not ray.is_initialized():
            if self.address is None:
                ray.init(num_cpus=self.num_cpus or default_workers(), include_dashboard=False,
                         logging_level=logging.WARNING)
            else:
                ray.init(address=self.address, runtime_env=self.runtime_env(), logging_level=logging.WARNING)
            self._started = True
        try:
            self.nodes = check_nodes(self.check_timeout_s)
        except BaseException:
            self.__exit__(None, None, None)
            raise
        log.info("ray cluster resources: %s", ray.cluster_resources())
        # retries are the engine's (see the module docstring): a lost node fails the task here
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


def check_nodes(timeout_s: float) -> list[dict[str, Any]]:
    """Run one small task on every alive node that has CPUs and compare what it computes with
    against the driver (:mod:`.nodecheck`); returns the nodes' environments.

    A node that cannot import mav_sat, or imports another mav_sat source, would fail every task
    or give other weights under this code's version: that raises. Other differences (Python,
    numpy, numba, Ray, ...) are logged as one warning line: the sweep runs, but its weights may
    differ from a run elsewhere.

    Raises:
        ClusterError: no node has CPUs, or a node's mav_sat is missing or different.
        TimeoutError: a node did not answer within ``timeout_s``.
    """
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    ray.cloudpickle.register_pickle_by_value(nodecheck)  # runs where mav_sat is missing, too
    nodes = [n for n in ray.nodes() if n.get("Alive") and n.get("Resources", {}).get("CPU", 0) > 0]
    if not nodes:
        raise ClusterError("the Ray cluster has no alive node with CPUs; start a worker node with "
                         "'ray start --address HEAD:PORT' (see docs/cluster.md)")
    probe = ray.remote(num_cpus=0, max_retries=0)(nodecheck.node_environment)
    refs = [probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote()
            for n in nodes]
    ready, pending = ray.wait(refs, num_returns=len(refs), timeout=timeout_s)
    if pending:
        raise TimeoutError(f"{len(pending)} of {len(refs)} Ray node(s) did not run the environment check "
                           f"within {timeout_s:.0f} s; see the nodes' logs (runtime_env_setup-*.log)")
    envs = ray.get(refs)
    for env, n in zip(envs, nodes, strict=True):  # the address the node joined with, not the host's first one
        env["node_ip"] = n.get("NodeManagerAddress", env["node_ip"])
    driver = nodecheck.environment()
    fatal, other = [], []
    for env in envs:
        problems = nodecheck.mismatches(driver, env)
        code = [p for p in problems if p.startswith("mav_sat")]
        if code:
            fatal.append(nodecheck.describe(env, problems))
        elif problems:
            other.append(nodecheck.describe(env, problems))
    if fatal:
        raise ClusterError("Ray node(s) cannot run this mav_sat: " + " | ".join(fatal)
                         + "; ship the code (drop --no-ray-ship-code) or install this mav_sat on every node")
    if other:
        log.warning("Ray node(s) differ from the driver, weights may differ from a run elsewhere: %s",
                    " | ".join(other))
    log.info("ray: %d node(s) with CPUs checked (%s), mav_sat source sha256 %s", len(envs),
             ", ".join(sorted(str(e["node_ip"]) for e in envs)),
             (driver["mav_sat"] or {}).get("source_sha256", "?")[:12])
    return envs


def make_backend(name: Executor, workers: int | None = None, address: str | None = None,
                 ship_code: bool = True) -> LocalBackend | RayBackend:
    """The backend called ``name`` (``"local"`` or ``"ray"``)."""
    if name == "local":
        if address is not None:
            raise ValueError("--address is for the ray backend; drop it or use --executor ray")
        return LocalBackend(workers)
    if name == "ray":
        if address is not None and workers is not None:
            raise ValueError("--workers sets the CPUs of a local Ray; a cluster's are its nodes' (drop --workers)")
        return RayBackend(address, num_cpus=workers, ship_code=ship_code)
    raise ValueError(f"backend must be one of {BACKENDS}, got {name!r}")
