"""Shared test fixtures, and the test tiers.

Tiers (``--tier``; README "Tests"):

* ``fast`` (``make test``): everything that is not marked ``firmware``, ``cluster`` or ``slow``.
  The rest is deselected, with one line at the end that says how many and how to run them.
* ``slow`` (``make test-slow``): only the tests the fast tier leaves out.
* ``full`` (``make test-full``, ``.ci/run``): all of them.

Without ``--tier``, a bare ``pytest`` (no paths, no ``-m``) runs the fast tier; naming files,
test ids or a marker expression runs what was named, whatever its tier.

The markers are kept by rules here, not by memory: a test that uses the ``px4_sih`` /
``arducopter`` fixtures, or any test of a module that starts real firmware, is ``firmware``;
and starting real firmware or a Ray cluster from a test without the marker fails that test
(:func:`require_marker`), so a new test cannot slip into the fast tier by forgetting it.

With ``MAV_SAT_REQUIRE_ALL=1`` (``.ci/run`` sets it) a ``firmware`` or ``cluster`` test that
skips fails instead: CI must run them. On a user's machine they skip in one line.

Under pytest-xdist (``make test-slow``: ``-n 4 --dist loadgroup``) the tier is decided by the
controller and passed to the workers, each worker deselects the same tests and the controller
prints the one-line summary from a worker's counts; the marker rules and ``MAV_SAT_REQUIRE_ALL``
act in the worker that runs the test. Tests that share a module's autopilot or cluster carry an
``xdist_group`` mark, so they stay in one worker; each worker has its own firmware instance
numbers (``firmware_fixtures.instance_numbers``).

Hypothesis budgets come from profiles (``--hypothesis-profile fast|full``; by default the
tier's), not from ``max_examples`` in the tests.
"""

from __future__ import annotations

import os
from collections import Counter

import numpy as np
import pytest
import tiers  # tests/ is on sys.path
from hypothesis import HealthCheck, settings

from mav_sat.learning.scenario import Scenario

#: Markers that keep a test out of the fast tier, in the order the summary names them.
OUTSIDE_FAST = ("firmware", "cluster", "slow")
#: Fixtures that start real firmware.
FIRMWARE_FIXTURES = frozenset({"px4_sih", "arducopter"})
REQUIRE_ALL_ENV = "MAV_SAT_REQUIRE_ALL"
DESELECTED_KEY = "mav_sat_deselected"

settings.register_profile("fast", max_examples=60, deadline=None,
                          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
settings.register_profile("full", max_examples=300, deadline=None,
                          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

_deselected: Counter[str] = Counter()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--tier", choices=("fast", "slow", "full"), default=None,
                     help="which tests to run: fast (make test), slow (only the rest) or full (all); default: fast "
                          "for a bare pytest, full when paths, test ids or -m are given")


def tier(config: pytest.Config) -> str:
    chosen = config.getoption("--tier")
    if chosen:
        return str(chosen)
    named = config.args_source != pytest.Config.ArgsSource.TESTPATHS
    return "full" if named or config.getoption("-m") else "fast"


def pytest_configure(config: pytest.Config) -> None:
    if not hasattr(config, "workerinput"):
        # pytest-xdist's workers get this process's options, but their own argument list (never the
        # testpaths): the tier is decided here, once, and passed on
        config.option.tier = tier(config)
    if not config.getoption("--hypothesis-profile", default=None):
        settings.load_profile("fast" if tier(config) == "fast" else "full")
    # every start of real firmware from a test, whichever helper starts it, checks the marker
    from mav_sat.experiments.harness.firmware import FirmwareInstance

    start = FirmwareInstance.start
    if not getattr(start, "_checks_marker", False):
        def checked_start(self: FirmwareInstance) -> FirmwareInstance:
            tiers.require_marker("firmware", f"real firmware ({self.kind})")
            return start(self)

        checked_start._checks_marker = True  # type: ignore[attr-defined]
        FirmwareInstance.start = checked_start  # type: ignore[method-assign]


def _auto_markers(item: pytest.Item) -> None:
    if FIRMWARE_FIXTURES & set(getattr(item, "fixturenames", ())) and item.get_closest_marker("firmware") is None:
        item.add_marker(pytest.mark.firmware)


@pytest.hookimpl(tryfirst=True)  # before pytest-xdist reads the xdist_group marks (cpu_lanes)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        _auto_markers(item)
    _select_tier(config, items)
    cpu_lanes(config, items)


def cpu_lanes(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Under ``--dist loadgroup`` (make test-slow), the tests that keep a core busy run in at most
    one worker per core, so that they never starve each other or the real-time flights.

    Every test not marked ``firmware`` (fake closed loops at speed-ups above 1, the fuzz, the
    policy files, Ray) is put in one of ``min(cores, workers - 1)`` lanes (an ``xdist_group`` each,
    round robin in collection order; every ``cluster`` test in lane 0, so one worker runs them one
    after another). The real-firmware tests, which mostly wait on flights at speed-up 1 (PX4 SIH
    and ArduCopter each used about a tenth of a core in flight, measured), fill the other workers
    and every worker whose lane is done."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "0"))
    # in a worker, where the collection runs, pytest-xdist has set ``dist`` to "no" and kept
    # "loadgroup" as an option of its own (xdist/remote.py setup_config)
    loadgroup = getattr(config.option, "loadgroup", False) or getattr(config.option, "dist", "no") == "loadgroup"
    if not loadgroup or workers < 2:
        return
    lanes = max(1, min(os.cpu_count() or 1, workers - 1))
    n = 0
    for item in items:
        if item.get_closest_marker("firmware") is not None or item.get_closest_marker("xdist_group") is not None:
            continue
        if item.get_closest_marker("cluster") is not None:
            lane = 0
        else:
            lane, n = n % lanes, n + 1
        item.add_marker(pytest.mark.xdist_group(f"cpu-lane-{lane}"))


def _select_tier(config: pytest.Config, items: list[pytest.Item]) -> None:
    which = tier(config)
    if which == "full":
        return
    keep, drop = [], []
    for item in items:
        outside = [m for m in OUTSIDE_FAST if item.get_closest_marker(m) is not None]
        if (which == "fast") == (not outside):
            keep.append(item)
        else:
            drop.append(item)
            _deselected[outside[0] if outside else "fast"] += 1
    if drop:
        config.hook.pytest_deselected(items=drop)
        items[:] = keep


def pytest_sessionfinish(session: pytest.Session) -> None:
    if hasattr(session.config, "workeroutput"):  # a pytest-xdist worker: its counts go to the controller
        session.config.workeroutput[DESELECTED_KEY] = dict(_deselected)  # type: ignore[attr-defined]


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):  # type: ignore[no-untyped-def]
    """pytest-xdist's controller collects nothing itself: every worker deselected the same tests, so
    the summary takes one worker's counts."""
    counts = getattr(node, "workeroutput", {}).get(DESELECTED_KEY)
    if counts and not _deselected:
        _deselected.update(counts)


def pytest_terminal_summary(terminalreporter, exitstatus, config):  # type: ignore[no-untyped-def]
    if not _deselected:
        return
    parts = ", ".join(f"{n} {k}" for k, n in sorted(_deselected.items()))
    if tier(config) == "fast":
        terminalreporter.write_line(f"fast tier: {sum(_deselected.values())} tests not run ({parts}); "
                                    "`make test-full` runs every tier, `make test-slow` only these")
    else:
        terminalreporter.write_line(f"{tier(config)} tier: {sum(_deselected.values())} fast-tier tests not run")


def pytest_runtest_setup(item: pytest.Item) -> None:
    tiers.current["item"] = item


def pytest_runtest_teardown(item: pytest.Item) -> None:
    tiers.current["item"] = None


@pytest.fixture
def paper4() -> Scenario:
    return Scenario(n_agents=4)


@pytest.fixture
def paper2() -> Scenario:
    return Scenario(n_agents=2)


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


# Real-firmware fixtures (px4_sih, arducopter): skipped with one line where the firmware is absent.
from firmware_fixtures import arducopter, fold_skip_report, px4_sih  # noqa: E402, F401  (tests/ is on sys.path)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):  # type: ignore[no-untyped-def]
    outcome = yield
    report = outcome.get_result()
    fold_skip_report(item, report)
    if (report.skipped and os.environ.get(REQUIRE_ALL_ENV) == "1" and not hasattr(report, "wasxfail")
            and any(item.get_closest_marker(m) is not None for m in ("firmware", "cluster"))):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        report.outcome = "failed"
        report.longrepr = (f"{REQUIRE_ALL_ENV}=1: this firmware/cluster test must run here, but it skipped: "
                           f"{reason}")
