"""A real multi-node Ray cluster on this machine, for the cluster tests.

Every node is its own ``ray start --block`` process on 127.0.0.1, started in its own process
group and stopped by killing that group (never ``ray stop``, which would end every Ray process
on the machine, other people's included). The head has no CPUs, so every task runs on a worker
node. Worker nodes run from a second virtual environment that has the project's dependencies
at the same versions but not mav_sat (:func:`make_env_without_mav_sat`), as a machine of a
real cluster would, and can be started in a private mount namespace where a directory of the
driver's (the sweep's ``--out``) is covered by an empty tmpfs: a task that wrote there would
write into the node's own empty directory, never into the driver's.

Authentication: Ray 2.61 requires a token (``RAY_AUTH_MODE=token`` is its default). The cluster
makes its own (:func:`make_token`) in a HOME of its own under its root, and every node, driver
and probe gets it through :meth:`LocalCluster.env` (``HOME`` and ``RAY_AUTH_TOKEN_PATH``), so
nothing depends on a ``~/.ray/auth_token`` that an earlier run left behind, and nothing is
written there.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import sysconfig
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import psutil
import tiers

#: Per node; Ray's default (30 % of RAM, in /dev/shm) for each of several nodes on one machine
#: is more than the machine has. Sweep results are about 0.5 MB each.
OBJECT_STORE_BYTES = 200 * 1024 * 1024
START_TIMEOUT_S = 180.0  # a loaded 2-core machine has taken 25 s per node


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def make_env_without_mav_sat(root: Path) -> Path:
    """A virtual environment under ``root`` whose site-packages links every distribution of
    this interpreter's (the project venv's) except mav_sat and its editable finder; returns its
    python. Raises RuntimeError if mav_sat can still be imported there."""
    base_python = Path(sys.base_prefix) / "bin" / f"python{sys.version_info.major}.{sys.version_info.minor}"
    venv = root / "venv"
    subprocess.run([str(base_python), "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    python = venv / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               check=True, capture_output=True, text=True, timeout=60).stdout.strip())
    ours = Path(sysconfig.get_paths()["purelib"])
    for entry in ours.iterdir():
        name = entry.name
        if name.startswith("__editable__") or name.startswith("mav_sat") or name == "__pycache__":
            continue
        if name.endswith(".pth") and "mav_sat" in entry.read_text(errors="replace"):
            continue
        link = site / name
        if not link.exists():
            link.symlink_to(entry)
    probe = subprocess.run([str(python), "-c", "import mav_sat"], cwd=root, capture_output=True, text=True,
                           timeout=60, env=clean_env())
    if probe.returncode == 0:
        raise RuntimeError(f"mav_sat is importable in {venv}; the worker node would not need the shipped code")
    deps = subprocess.run([str(python), "-c", "import numpy, numba, ray, scipy"], cwd=root, capture_output=True,
                          text=True, timeout=120, env=clean_env())
    if deps.returncode != 0:
        raise RuntimeError(f"{venv} lacks a dependency: {deps.stderr.strip().splitlines()[-1:]}")
    return python


def namespaces_missing() -> str | None:
    """Why this process cannot create the network and mount namespaces the cluster needs, or
    None if it can (root, or CAP_SYS_ADMIN, with unshare and nsenter installed)."""
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            return f"{tool} is not installed"
    r = subprocess.run(["unshare", "--net", "--mount", "true"], capture_output=True, text=True, timeout=30)
    return None if r.returncode == 0 else f"unshare --net --mount failed: {r.stderr.strip()}"


def loopback_only(argv: list[str]) -> list[str]:
    """``argv`` run in a new network namespace whose only interface is loopback (brought up)."""
    return ["unshare", "--net", "sh", "-c", 'ip link set lo up && exec "$@"', "sh", *argv]


def make_token(home: Path) -> Path:
    """A new Ray authentication token in ``home/.ray/auth_token``, made by Ray itself as a user
    makes one (``ray get-auth-token --generate`` with that HOME; the file is mode 0600)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_")}
    env.update(HOME=str(home), RAY_USAGE_STATS_ENABLED="0")
    home.mkdir(parents=True, exist_ok=True)
    subprocess.run([sys.executable, "-m", "ray.scripts.scripts", "get-auth-token", "--generate"], env=env,
                   cwd=home, check=True, capture_output=True, timeout=120)
    path = home / ".ray" / "auth_token"
    if len(path.read_text().strip()) < 32:
        raise RuntimeError(f"ray get-auth-token --generate left no token in {path}")
    return path


def auth_env(home: Path) -> dict[str, str]:
    """The environment entries that give a Ray process the token in ``home`` (made if missing)."""
    token = home / ".ray" / "auth_token"
    if not token.exists():
        make_token(home)
    return {"HOME": str(home), "RAY_AUTH_MODE": "token", "RAY_AUTH_TOKEN_PATH": str(token)}


def clean_env(home: Path | None = None) -> dict[str, str]:
    """This process's environment without what would let a node import the driver's code; with
    ``home``, that HOME and its Ray token (:func:`auth_env`)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_") and k != "PYTHONPATH"}
    env["RAY_USAGE_STATS_ENABLED"] = "0"
    env["RAY_raylet_start_wait_time_s"] = str(int(START_TIMEOUT_S))  # the default 30 s is short on a loaded machine
    if home is not None:
        env.update(auth_env(home))
    return env


@dataclass
class Node:
    """One ``ray start --block`` process (the leader of its own process group)."""

    name: str
    proc: subprocess.Popen[bytes]
    log: Path

    def raylet_pid(self) -> int:
        for child in psutil.Process(self.proc.pid).children(recursive=True):
            with contextlib.suppress(psutil.Error):
                if child.name() == "raylet":
                    return child.pid
        raise RuntimeError(f"node {self.name}: no raylet among the children of pid {self.proc.pid}")

    def kill_raylet(self) -> int:
        pid = self.raylet_pid()
        os.kill(pid, signal.SIGKILL)
        return pid

    def stop(self) -> None:
        """SIGKILL the node's process group and any of its processes that left the group."""
        try:
            family = psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.Error:
            family = []
        with contextlib.suppress(ProcessLookupError):
            os.killpg(self.proc.pid, signal.SIGKILL)
        for p in family:
            with contextlib.suppress(psutil.Error):
                p.kill()
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(timeout=30)


class LocalCluster:
    """Head (0 CPUs, project python) plus worker nodes (1 CPU each, python without mav_sat),
    all in one private network namespace whose only interface is loopback.

    Why a namespace: Ray 2.6x replaces ``--node-ip-address 127.0.0.1`` by the host's routable
    address (``resolve_ip_for_localhost``) and its servers listen on every interface; inside
    ``unshare --net`` the host's address does not exist, so every node registers as 127.0.0.1
    and nothing is reachable from, or sent to, outside. The head's ``unshare`` creates the
    namespace; workers and drivers join it with ``nsenter`` (:meth:`command`).
    """

    def __init__(self, root: Path | None = None) -> None:
        # short: Ray's socket paths under the temp dir must fit in 107 bytes
        self.root = Path(tempfile.mkdtemp(prefix="mr", dir="/tmp")) if root is None else root
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.home = self.root / "home"
        self.nodes: list[Node] = []
        self.worker_python: Path | None = None
        self._netns: str | None = None
        self._hidden: dict[str, Path | None] = {}
        self._replaced = 0

    def env(self, base: dict[str, str] | None = None) -> dict[str, str]:
        """``base`` (default: :func:`clean_env`) with this cluster's HOME and token."""
        env = dict(clean_env() if base is None else base)
        env.update(auth_env(self.home))
        return env

    def _ports(self) -> list[str]:
        return ["--object-store-memory", str(OBJECT_STORE_BYTES),
                "--node-manager-port", str(free_port()), "--object-manager-port", str(free_port()),
                "--dashboard-agent-listen-port", str(free_port()), "--dashboard-agent-grpc-port", str(free_port()),
                "--metrics-export-port", str(free_port()), "--runtime-env-agent-port", str(free_port())]

    def command(self, argv: list[str]) -> list[str]:
        """``argv`` run inside the cluster's network namespace."""
        if self._netns is None:
            raise RuntimeError("start the head first")
        return ["nsenter", f"--net={self._netns}", *argv]

    def _start(self, name: str, argv: list[str]) -> Node:
        log = self.root / f"{name}.log"
        with open(log, "wb") as fh:
            proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, cwd=self.root,
                                    env=self.env(), start_new_session=True)
        node = Node(name, proc, log)
        self.nodes.append(node)
        return node

    def start_head(self) -> Node:
        tiers.require_marker("cluster", "a Ray cluster")
        tmp = self.root / "h"
        argv = [sys.executable, "-m", "ray.scripts.scripts", "start", "--head", "--num-cpus", "0",
                "--node-ip-address", "127.0.0.1", "--port", str(self.port), "--include-dashboard", "false",
                "--ray-client-server-port", str(free_port()), "--temp-dir", str(tmp), "--disable-usage-stats",
                *self._ports(), "--block"]
        node = self._start("head", loopback_only(argv))
        self._netns = f"/proc/{node.proc.pid}/ns/net"
        self.wait_for_nodes(1)
        return node

    def add_worker(self, name: str, num_cpus: int = 1, hide: Path | None = None) -> Node:
        """A worker node; ``hide``: a directory the node sees as an empty tmpfs."""
        if self.worker_python is None:
            self.worker_python = make_env_without_mav_sat(self.root / "env")
        tmp = self.root / name
        argv = [str(self.worker_python), "-m", "ray.scripts.scripts", "start", "--address", self.address,
                "--num-cpus", str(num_cpus), "--node-ip-address", "127.0.0.1", "--temp-dir", str(tmp),
                "--disable-usage-stats", *self._ports(), "--block"]
        if hide is not None:
            hide.mkdir(parents=True, exist_ok=True)
            argv = ["unshare", "--mount", "--propagation", "private", "sh", "-c",
                    'mount -t tmpfs tmpfs "$0" && exec "$@"', str(hide), *argv]
        node = self._start(name, self.command(argv))
        self._hidden[name] = hide
        self.wait_for_nodes(sum(n.proc.poll() is None for n in self.nodes))
        return node

    def workers(self) -> list[Node]:
        """The worker nodes whose ``ray start`` still runs."""
        return [n for n in self.nodes if n.name != "head" and n.proc.poll() is None]

    def replace_dead_workers(self) -> list[Node]:
        """A new worker node (same CPUs and hidden directory, a new name) for each one whose
        ``ray start`` has exited (a test killed its raylet), then until the GCS lists exactly the
        running nodes as alive, so that the next test of a shared cluster finds it as the first
        one did. Returns the new nodes."""
        dead = [n for n in self.nodes if n.name != "head" and n.proc.poll() is not None]
        new = []
        for node in dead:
            node.stop()
            self.nodes.remove(node)
            self._replaced += 1
            new.append(self.add_worker(f"{node.name[:2]}r{self._replaced}", hide=self._hidden.get(node.name)))
        self.wait_for_nodes(len(self.nodes), exact=True)
        return new

    def wait_for_nodes(self, n: int, exact: bool = False) -> None:
        """Until the GCS lists ``n`` alive nodes (with ``exact``, no more either: a node whose
        raylet was killed is listed alive until the GCS's health checks miss it). Asked by a probe
        process inside the namespace with Ray's GCS client (not public API; a readiness probe only,
        so that this process never becomes a driver of the cluster)."""
        probe = (
            "import sys, time\n"
            "from ray._raylet import GcsClient\n"
            "from ray.core.generated.gcs_pb2 import GcsNodeInfo\n"
            f"deadline = time.monotonic() + {START_TIMEOUT_S}\n"
            "while time.monotonic() < deadline:\n"
            "    try:\n"
            f"        info = GcsClient(address='{self.address}').get_all_node_info(timeout=5)\n"
            f"        alive = sum(i.state == GcsNodeInfo.ALIVE for i in info.values())\n"
            f"        if alive {'==' if exact else '>='} {n}:\n"
            "            sys.exit(0)\n"
            "    except Exception:\n"
            "        pass\n"
            "    time.sleep(0.5)\n"
            "sys.exit(1)\n")
        proc = subprocess.Popen(self.command([sys.executable, "-c", probe]), env=self.env(), cwd=self.root,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while proc.poll() is None:
                for node in self.nodes:
                    if node.proc.poll() is not None:
                        raise RuntimeError(f"ray node {node.name} exited ({node.proc.returncode}): "
                                           f"{node.log.read_text(errors='replace')[-2000:]}")
                time.sleep(0.5)
        finally:
            if proc.poll() is None:
                proc.kill()
            proc.wait(timeout=10)
        if proc.returncode != 0:
            last = self.nodes[-1]
            raise TimeoutError(f"{n} ray node(s) not alive at {self.address} within {START_TIMEOUT_S} s; "
                               f"{last.name}'s log ends: {last.log.read_text(errors='replace')[-1500:]}")

    def stop(self) -> None:
        for node in reversed(self.nodes):
            node.stop()
        self.nodes.clear()
        shutil.rmtree(self.root, ignore_errors=True)
