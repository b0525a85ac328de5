"""A private network namespace (loopback only) for real autopilots and their clients.

:class:`NetNamespace` starts one small holder process with ``unshare -n`` that brings ``lo``
up and then sleeps; the namespace lives as long as that process. Everything that must share
the namespace joins it:

* child processes through ``nsenter --target PID --net -- CMD`` (:meth:`NetNamespace.popen`);
  ``nsenter`` execs the command, so the PID of the returned ``Popen`` is the command's own;
* sockets of the calling Python process through :meth:`NetNamespace.entered`, which switches
  the *calling thread* into the namespace with ``setns(2)`` and back again. A socket keeps the
  namespace it was created in, so a pymavlink connection opened inside the ``with`` block talks
  to the autopilot in the namespace for the rest of its life, while other threads and later
  sockets of the process stay on the host's network.

Only loopback exists inside, so nothing started there can reach another address, and parallel
namespaces cannot fight over ports. Needs Linux, root (or CAP_SYS_ADMIN), and util-linux's
``unshare``/``nsenter``. Every wait is bounded; :meth:`NetNamespace.close` stops the holder by its
PID (process group). Standard library only; imports nothing of mav_sat.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import select
import shutil
import signal
import subprocess
import threading
from collections.abc import Iterator, Sequence
from typing import IO, Any

CLONE_NEWNET = 0x40000000  # <sched.h>

_HOLDER = "ip link set lo up && echo ready && exec sleep infinity"


class NamespaceError(RuntimeError):
    """The namespace could not be made or joined; the message says why and what to check."""


def namespaces_unavailable() -> str | None:
    """``None`` when :class:`NetNamespace` can work here, else a one-line reason."""
    for tool in ("unshare", "nsenter", "ip"):
        if shutil.which(tool) is None:
            return f"`{tool}` not found (util-linux / iproute2 needed for a private network namespace)"
    if os.geteuid() != 0:
        return "a private network namespace (unshare -n) needs root here"
    return None


class NetNamespace:
    """One network namespace with ``lo`` up, held open by a ``sleep`` process.

    Use as a context manager, or call :meth:`close`. ``pid`` is the holder's PID, the target of
    ``nsenter --target``.
    """

    def __init__(self, ready_timeout_s: float = 10.0) -> None:
        why = namespaces_unavailable()
        if why:
            raise NamespaceError(why)
        self._proc = subprocess.Popen(["unshare", "-n", "sh", "-c", _HOLDER], stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, stdin=subprocess.DEVNULL, start_new_session=True)
        self._lock = threading.Lock()
        assert self._proc.stdout is not None  # PIPE was asked for
        ready, _, _ = select.select([self._proc.stdout], [], [], ready_timeout_s)
        line = self._proc.stdout.readline() if ready else b""
        if line.strip() != b"ready":
            err = b""
            self.close()
            if self._proc.stderr is not None:
                err = self._proc.stderr.read() or b""
            raise NamespaceError(f"network namespace not ready within {ready_timeout_s} s: "
                                 f"{err.decode(errors='replace').strip() or 'no output'}")

    @property
    def pid(self) -> int:
        """PID of the holder process (``nsenter --target PID --net``)."""
        return self._proc.pid

    def nsenter_prefix(self) -> list[str]:
        """The argv prefix that runs a command inside this namespace."""
        return ["nsenter", "--target", str(self.pid), "--net", "--"]

    def popen(self, argv: Sequence[str], **kwargs: Any) -> subprocess.Popen[Any]:
        """Start ``argv`` inside the namespace in a new session (process group = its PID)."""
        kwargs.setdefault("start_new_session", True)
        kwargs.setdefault("stdin", subprocess.DEVNULL)
        return subprocess.Popen([*self.nsenter_prefix(), *argv], **kwargs)

    def run(self, argv: Sequence[str], timeout_s: float, **kwargs: Any) -> subprocess.CompletedProcess[Any]:
        """Run ``argv`` inside the namespace to completion, killed (its group) after ``timeout_s``.

        ``capture_output=True`` as in :func:`subprocess.run`; other keywords go to ``Popen``.
        """
        if kwargs.pop("capture_output", False):
            kwargs.update(stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        proc = self.popen(argv, **kwargs)
        try:
            out, err = proc.communicate(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            stop_process(proc, 5.0)
            out, err = proc.communicate(timeout=5.0)
            raise subprocess.TimeoutExpired(list(argv), timeout_s, out, err) from None
        return subprocess.CompletedProcess(list(argv), proc.returncode, out, err)

    @contextlib.contextmanager
    def entered(self) -> Iterator[None]:
        """Switch the calling thread into the namespace for the ``with`` block (sockets made here stay in it)."""
        libc = ctypes.CDLL(None, use_errno=True)
        with self._lock:
            own = os.open("/proc/thread-self/ns/net", os.O_RDONLY)
            target = os.open(f"/proc/{self.pid}/ns/net", os.O_RDONLY)
            try:
                if libc.setns(target, CLONE_NEWNET) != 0:
                    raise NamespaceError(f"setns into the namespace of PID {self.pid}: "
                                         f"{os.strerror(ctypes.get_errno())}")
                try:
                    yield
                finally:
                    if libc.setns(own, CLONE_NEWNET) != 0:  # pragma: no cover - the kernel refusing this is fatal
                        raise NamespaceError(f"setns back to the host namespace: {os.strerror(ctypes.get_errno())}")
            finally:
                os.close(own)
                os.close(target)

    def close(self) -> None:
        """Stop the holder (the namespace goes when its last process does)."""
        stop_process(self._proc, 5.0)
        for stream in (self._proc.stdout,):
            if stream is not None:
                stream.close()

    def __enter__(self) -> NetNamespace:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def stop_process(proc: subprocess.Popen[Any], timeout_s: float, log: IO[str] | None = None) -> int | None:
    """SIGTERM the process group of ``proc`` (it was started in a new session), SIGKILL after ``timeout_s``.

    Returns the exit code (``None`` only if even SIGKILL did not end it within ``timeout_s``).
    """
    if proc.poll() is not None:
        return proc.returncode
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass
        try:
            return proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            if log is not None:
                log.write(f"PID {proc.pid} still running {timeout_s} s after {sig.name}\n")
    return proc.poll()
