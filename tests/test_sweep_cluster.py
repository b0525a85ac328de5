"""Sweeps on a real multi-node Ray cluster on this machine (issue 14).

The head (no CPUs) runs from the project's environment; the worker nodes run from a second
virtual environment without mav_sat, so the code reaches them only through the runtime
environment the driver ships, and in a mount namespace where the sweep's output directory is
an empty tmpfs, so only the driver can have written the results. Every node and the driver
(``mav-sat sweep`` in a subprocess) share a network namespace that has only loopback, and
each node is stopped by killing its own process group. The driver runs from a working
directory without mav_sat: Ray adds the driver's working directory to the workers'
``sys.path``, which on one machine would hand them the package by accident.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import psutil
import pytest

from mav_sat.experiments.harness.sweep import (
    Grid,
    LocalBackend,
    Task,
    file_path,
    parse_overrides,
    result_path,
    run_tasks,
)
from mav_sat.policy import load_policy

pytest.importorskip("ray")

from ray_cluster import LocalCluster, Node, loopback_only, namespaces_missing  # noqa: E402 (after the importorskip)

pytestmark = [pytest.mark.integration, pytest.mark.cluster, pytest.mark.timeout(900)]
SWEEP = ["--agents", "2", "--reward", "G,D", "--runs", "2", "--episodes", "300", "--seed", "3",
         "--eval-episodes", "20", "--set", "chunk_episodes=100", "--set", "eval_every=100",
         "--set", "eval_episodes=20"]


def grid() -> Grid:
    """The grid ``SWEEP`` describes."""
    return Grid(agents=(2,), rewards=("G", "D"), runs=2, episodes=300, final_eval_episodes=20, base_seed=3,
                overrides=parse_overrides(["chunk_episodes=100", "eval_every=100", "eval_episodes=20"]))


def weights(out: Path, tasks: list[Task]) -> dict[str, bytes]:
    return {t.key: load_policy(file_path(out, t.key, "policy.npz")).weights.tobytes() for t in tasks}


@pytest.fixture(scope="module")
def shared_cluster() -> Iterator[LocalCluster]:
    """The one cluster of every test here (each test gets it through :func:`cluster`); its HOME
    and token are its own (:class:`LocalCluster`), so it needs nothing an earlier run left."""
    if (why := namespaces_missing()) is not None:
        pytest.skip(f"a loopback-only cluster needs network and mount namespaces: {why}")
    c = LocalCluster()
    try:
        c.start_head()
        c.add_worker("w0", hide=c.root / "drv")
        c.add_worker("w1", hide=c.root / "drv")
        yield c
    finally:
        c.stop()


@pytest.fixture
def cluster(shared_cluster: LocalCluster) -> LocalCluster:
    """The shared cluster as the first test found it: a head and two worker nodes alive (a worker
    that an earlier test killed is replaced), so that every test passes alone and in any order."""
    shared_cluster.replace_dead_workers()
    assert len(shared_cluster.workers()) == 2
    return shared_cluster


@pytest.fixture(scope="module")
def local_weights(tmp_path_factory: pytest.TempPathFactory) -> dict[str, bytes]:
    """The grid trained once by the local backend: what every Ray run here must reproduce."""
    out = tmp_path_factory.mktemp("local")
    rep = run_tasks(grid().train_tasks(), out, LocalBackend(2), progress=False)
    assert rep.ok
    w = weights(out, grid().train_tasks())
    # different seeds give different weights, so the comparisons with it are not vacuous
    assert w[grid().train_key(2, "D", 0)] != w[grid().train_key(2, "D", 1)]
    return w


def driver(cluster: LocalCluster, argv: list[str], timeout_s: float = 600) -> subprocess.CompletedProcess[str]:
    """``python -m mav_sat.cli ARGV`` in the cluster's namespace, from a directory without mav_sat."""
    cwd = cluster.root / "driver"
    cwd.mkdir(exist_ok=True)
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    if "PYTHONPATH" in env:  # a checkout run with PYTHONPATH=tree: keep it absolute
        env["PYTHONPATH"] = os.pathsep.join(str(Path(p).resolve()) for p in env["PYTHONPATH"].split(os.pathsep))
    return subprocess.run(cluster.command([sys.executable, "-m", "mav_sat.cli", *argv]), cwd=cwd,
                          env=cluster.env(env), capture_output=True, text=True, timeout=timeout_s)


def sweep(cluster: LocalCluster, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    return driver(cluster, ["sweep", *SWEEP, "--executor", "ray", "--address", cluster.address, "--out", str(out),
                            "--no-progress", "--json", *extra])


def test_code_not_shipped_is_reported_up_front(cluster: LocalCluster) -> None:
    r = sweep(cluster, cluster.root / "drv" / "no-ship", "--no-ray-ship-code")
    assert r.returncode == 2, r.stderr
    line = r.stderr.strip().splitlines()[-1]
    assert "node 127.0.0.1" in line and "mav_sat cannot be imported" in line and "--no-ray-ship-code" in line
    assert not (cluster.root / "drv" / "no-ship" / "train").exists()  # nothing ran


def test_two_node_sweep_ships_code_and_matches_local(cluster: LocalCluster, local_weights: dict[str, bytes]) -> None:
    tasks = grid().train_tasks()
    out = cluster.root / "drv" / "two-node"
    r = sweep(cluster, out)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["ran"] == len(tasks) and not s["failed"] and s["stored_twice"] == 0
    assert weights(out, tasks) == local_weights
    # the results exist on the driver's disk only: every worker node sees that directory empty,
    # and imported the shipped copy of mav_sat from its own Ray temp dir
    assert len(list(out.rglob("*.json"))) == len(tasks) + 2  # results, sweep.json, summary.json
    probe = ("import json, os, ray\nfrom ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy as A\n"
             "ray.init(address=os.environ['ADDR'], logging_level='WARNING')\n"
             "nodes = [n for n in ray.nodes() if n['Alive'] and n['Resources'].get('CPU')]\n"
             "ls = ray.remote(num_cpus=0)(lambda path: os.listdir(path))\n"
             "print(json.dumps([[n['NodeManagerAddress'], ray.get(ls.options(scheduling_strategy=A(n['NodeID'], "
             "soft=False)).remote(os.environ['OUT']), timeout=120)] for n in nodes]))\n")
    env = {**os.environ, "ADDR": cluster.address, "OUT": str(out.parent), "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("PYTHONPATH", None)
    seen = subprocess.run(cluster.command([sys.executable, "-c", probe]), cwd=cluster.root, env=cluster.env(env),
                          capture_output=True, text=True, timeout=300)
    assert seen.returncode == 0, seen.stderr[-2000:]
    assert json.loads(seen.stdout.strip().splitlines()[-1]) == [["127.0.0.1", []], ["127.0.0.1", []]]
    shipped = {p.resolve() for n in cluster.workers()
               for p in (cluster.root / n.name).glob("session_2*/runtime_resources/py_modules_files/*/mav_sat")}
    assert len(shipped) == 2, shipped


def test_a_local_ray_instance_gives_the_local_backends_weights(tmp_path: Path, local_weights: dict[str, bytes]) -> None:
    """``--executor ray`` without ``--address``: the backend starts a local Ray instance (the one
    path the cluster above cannot take) and shuts it down when the driver ends. Pinned to
    loopback: the driver runs in a network namespace whose only interface is lo, with a HOME of
    its own, where Ray's ``ray.init()`` writes the token it makes (never ``~/.ray``)."""
    if (why := namespaces_missing()) is not None:
        pytest.skip(f"pinning Ray to loopback needs a network namespace: {why}")
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    env["HOME"] = str(tmp_path / "home")
    if "PYTHONPATH" in env:
        env["PYTHONPATH"] = os.pathsep.join(str(Path(p).resolve()) for p in env["PYTHONPATH"].split(os.pathsep))
    out = tmp_path / "ray"
    argv = ["-v", "sweep", *SWEEP, "--executor", "ray", "--workers", "2", "--out", str(out), "--no-progress", "--json"]
    r = subprocess.run(loopback_only([sys.executable, "-m", "mav_sat.cli", *argv]), cwd=tmp_path, env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "ray: 1 node(s) with CPUs checked (127.0.0.1)" in r.stderr
    tasks = grid().train_tasks()
    assert weights(out, tasks) == local_weights
    assert {json.loads(result_path(out, t.key).read_text())["run"]["backend"] for t in tasks} == {"ray"}


def _running_task(node: Node) -> bool:
    """A worker process of ``node`` is executing a sweep task (Ray titles it ``ray::execute``)."""
    try:
        procs = psutil.Process(node.proc.pid).children(recursive=True)
    except psutil.Error:
        return False
    for p in procs:
        try:
            if p.cmdline()[:1] == ["ray::execute"]:
                return True
        except psutil.Error:
            continue
    return False


def test_lost_node_loses_no_task_and_changes_no_weight(cluster: LocalCluster, local_weights: dict[str, bytes]) -> None:
    victim = next(n for n in cluster.nodes if n.name == "w1")
    killed: dict[str, Any] = {}
    stop = threading.Event()

    def kill_when_busy() -> None:
        while not stop.is_set() and not _running_task(victim):
            time.sleep(0.02)
        if not stop.is_set():
            killed["raylet_pid"] = victim.kill_raylet()

    tasks = grid().train_tasks()
    out = cluster.root / "drv" / "node-loss"
    killer = threading.Thread(target=kill_when_busy, daemon=True)
    killer.start()
    try:
        r = sweep(cluster, out, "--retries", "2")
    finally:
        stop.set()
        killer.join(timeout=5)
    assert "raylet_pid" in killed, "w1 never ran a task, so it was never killed"
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout)
    assert s["ran"] == len(tasks) and not s["failed"] and s["stored_twice"] == 0
    assert s["retried"] and set(s["retried"].values()) == {2}, s  # the task running on w1 ran again on w0
    assert weights(out, tasks) == local_weights
    for t in tasks:
        assert json.loads((out / f"{t.key}.json").read_text())["run"]["attempts"] == s["retried"].get(t.key, 1)
