"""Pytest fixtures for tests against real firmware (PX4 SIH, ArduCopter SITL).

``px4_sih`` and ``arducopter`` each give a started :class:`FirmwareInstance` in a network
namespace of its own, on a test instance number, with a fresh work folder that is deleted
afterwards; a test that asks for one is skipped with one line when that firmware (or
``unshare``) is missing. :func:`connect` opens a pymavlink connection *inside* the namespace
(bounded retries) and waits for the autopilot's HEARTBEAT. Tests using them carry
``@pytest.mark.firmware``.

Instance numbers come from :data:`instances`, a pool of this process's numbers
(:func:`instance_numbers`: ``MAV_SAT_FIRMWARE_INSTANCES``, and in a pytest-xdist worker its own
slice of them); a test that starts autopilots itself takes them there too (``instances.take(2)``
for a two-vehicle mission).

Speed-ups: ``MAV_SAT_PX4_SPEEDUP`` / ``MAV_SAT_ARDUCOPTER_SPEEDUP`` (read when the fixture
runs) override the defaults below, measured to stay reliable on a loaded 2-core host.
"""

from __future__ import annotations

import contextlib
import os
import signal
import time
from collections.abc import Callable, Iterator, Mapping
from typing import Any

import pytest
from pymavlink import mavutil

from mav_sat.experiments.harness.firmware import KINDS, TEST_INSTANCES, FirmwareInstance, find_firmware
from mav_sat.experiments.harness.netns import NetNamespace, namespaces_unavailable

PX4_SPEEDUP = 1.0
ARDUCOPTER_SPEEDUP = 1.0
GCS_SYSID = 245  # a ground station's system id (as mavsdk and QGC use)
GCS_COMPID = 190
XDIST_WORKER_ENV = "PYTEST_XDIST_WORKER"  # gw0, gw1, ... in a pytest-xdist worker (make test-slow)
XDIST_COUNT_ENV = "PYTEST_XDIST_WORKER_COUNT"


def instance_numbers(environ: Mapping[str, str] = os.environ) -> tuple[int, ...]:
    """This test process's instance numbers. ``MAV_SAT_FIRMWARE_INSTANCES=13,14,15`` picks other
    numbers than :data:`TEST_INSTANCES`: PX4's lock files are per number and shared by every
    namespace, so two test runs at once on one host need different ones. A pytest-xdist worker
    takes its own contiguous share of them (worker k of n: the k-th of n equal slices), so the
    workers of one run never share a number; each share must hold at least two (a two-vehicle
    mission, or a module's autopilot beside a fresh one)."""
    given = tuple(int(i) for i in environ.get("MAV_SAT_FIRMWARE_INSTANCES", "").split(",") if i.strip()) \
        or TEST_INSTANCES
    worker = environ.get(XDIST_WORKER_ENV)
    if not worker:
        return given
    k, n = int(worker.removeprefix("gw")), int(environ.get(XDIST_COUNT_ENV, "1"))
    share = len(given) // n
    if share < 2:
        raise pytest.UsageError(f"{n} test workers need at least {2 * n} firmware instance numbers, "
                                f"MAV_SAT_FIRMWARE_INSTANCES gives {len(given)}: {','.join(map(str, given))}")
    return given[k * share:(k + 1) * share]


class InstancePool:
    """Instance numbers handed out and taken back, so that no two autopilots of this process hold
    one at once (a module's shared autopilot beside a test's own).

    The numbers are read on the first :meth:`take`, not at import: a run of tests that start no
    firmware (``pytest -n 3 tests/test_start.py``) needs none, and a worker whose share is too small
    fails the firmware tests it runs, each in one line, instead of every worker failing to import
    this conftest and the run ending in "no tests ran"."""

    def __init__(self, numbers: Callable[[], tuple[int, ...]]) -> None:
        self._numbers = numbers
        self._free: list[int] | None = None

    @property
    def numbers(self) -> tuple[int, ...]:
        try:
            return self._numbers()
        except pytest.UsageError as e:
            pytest.fail(str(e), pytrace=False)

    @property
    def free(self) -> list[int]:
        if self._free is None:
            self._free = list(self.numbers)
        return self._free

    @contextlib.contextmanager
    def take(self, n: int = 1) -> Iterator[list[int]]:
        """``n`` free consecutive numbers (a team's ``instance_base + i``), not crossing 10 (PX4's
        ground-station port); a one-line failure when there are none."""
        for first in self.free:
            block = list(range(first, first + n))
            if all(b in self.free for b in block) and not (block[0] < 10 <= block[-1]):
                break
        else:
            pytest.fail(f"no {n} free consecutive firmware instance numbers among {self.numbers} "
                        f"(free: {self.free}); give more with MAV_SAT_FIRMWARE_INSTANCES", pytrace=False)
        for b in block:
            self.free.remove(b)
        try:
            yield block
        finally:
            self.free.extend(block)
            self.free.sort()


#: This process's instance numbers (:func:`instance_numbers`).
instances = InstancePool(instance_numbers)


def missing_reason() -> str:
    """One line naming everything missing for the real-firmware tests ("" when nothing is).

    Every fixture skips with this same line, so pytest's summary folds all such skips into one.
    """
    why = [namespaces_unavailable() or ""] + [find_firmware(kind)[1] for kind in KINDS]
    return "; ".join(w for w in why if w)


def _interrupt(signum: int, _frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _start(kind: str, speedup: float, **kwargs: Any) -> Iterator[FirmwareInstance]:
    fw, _ = find_firmware(kind)
    if fw is None or namespaces_unavailable():
        pytest.skip(f"real-firmware tests: {missing_reason()}")
    if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:  # a timeout's SIGTERM still stops the autopilots
        signal.signal(signal.SIGTERM, _interrupt)
    with instances.take() as (number,):
        ns = NetNamespace()
        inst = FirmwareInstance(fw, ns, number, speedup=speedup, **kwargs)
        try:
            yield inst.start()
        finally:
            inst.stop()
            ns.close()


def fold_skip_report(item: Any, report: Any) -> None:
    """Report every real-firmware skip at one place, so that ``-ra`` prints it on one line."""
    longrepr = report.longrepr
    if (report.skipped and item.get_closest_marker("firmware") is not None and isinstance(longrepr, tuple)
            and "real-firmware tests:" in str(longrepr[2])):
        report.longrepr = (__file__, _start.__code__.co_firstlineno, longrepr[2])


@pytest.fixture
def px4_sih() -> Iterator[FirmwareInstance]:
    yield from _start("px4-sih", float(os.environ.get("MAV_SAT_PX4_SPEEDUP", PX4_SPEEDUP)))


@pytest.fixture
def arducopter() -> Iterator[FirmwareInstance]:
    yield from _start("arducopter", float(os.environ.get("MAV_SAT_ARDUCOPTER_SPEEDUP", ARDUCOPTER_SPEEDUP)))


def connect(inst: FirmwareInstance, url: str | None = None, timeout_s: float = 30.0,
            source_system: int = GCS_SYSID, source_component: int = GCS_COMPID) -> Any:
    """A pymavlink connection made inside ``inst``'s namespace, after the autopilot's first HEARTBEAT.

    TCP (ArduCopter) is retried until the server listens; every wait ends by ``timeout_s``.
    """
    url = url or inst.companion_url
    deadline = time.monotonic() + timeout_s
    conn = None
    while conn is None:
        try:
            with inst.netns.entered():
                conn = mavutil.mavlink_connection(url, source_system=source_system,
                                                  source_component=source_component, autoreconnect=False)
        except OSError:
            if time.monotonic() > deadline or not inst.running():
                raise TimeoutError(f"cannot connect to {inst.kind} on {url} within {timeout_s} s:\n"
                                   f"{inst.log_tail()}") from None
            time.sleep(0.2)
    while True:
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=1.0)
        if hb is not None and hb.get_srcSystem() == inst.sysid and hb.get_srcComponent() == 1:
            conn.target_system, conn.target_component = inst.sysid, 1
            return conn
        if time.monotonic() > deadline or not inst.running():
            conn.close()
            raise TimeoutError(f"no HEARTBEAT from {inst.kind} sysid {inst.sysid} on {url} within {timeout_s} s:\n"
                               f"{inst.log_tail()}")
