"""Shared test fixtures."""

from __future__ import annotations

import numpy as np
import pytest

from mav_sat.learning.scenario import Scenario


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
    fold_skip_report(item, outcome.get_result())
