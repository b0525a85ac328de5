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
