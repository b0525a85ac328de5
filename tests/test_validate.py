"""``mav_sat._util.validate.requirement``: the one check behind every config's ``__post_init__``."""

from __future__ import annotations

import re

import pytest

from mav_sat._util.validate import lat_lon_in_range, requirement
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.training import TrainConfig
from mav_sat.onboard.controller.config import ControllerConfig
from mav_sat.onboard.tracker.config import TrackerConfig
from mav_sat.sitl.config import SitlConfig, parse_area_origin


def test_requirement_raises_one_line_with_its_context_and_passes_otherwise():
    need = requirement("invalid Thing")
    need(True, "never raised")
    with pytest.raises(ValueError, match=r"^invalid Thing: size must be >= 1, got 0$"):
        need(False, "size must be >= 1, got 0")
    with pytest.raises(ValueError, match=r"^--vehicles must be in 1\.\.250, got 0$"):
        requirement()(False, "--vehicles must be in 1..250, got 0")


@pytest.mark.parametrize(("make", "message"), [
    (lambda: Scenario(n_agents=0), "invalid Scenario: n_agents"),
    (lambda: TrainConfig(alpha0=2.0), "invalid TrainConfig: alpha0 must be in (0, 1], got 2.0"),
    (lambda: TrackerConfig(sensor_range_m=-1.0), "invalid TrackerConfig: sensor_range_m"),
    (lambda: ControllerConfig(agent=300), "invalid controller configuration: agent must be an integer in 0..254"),
    (lambda: SitlConfig(vehicles=0), "--vehicles must be in 1..250, got 0"),
])
def test_every_config_reports_through_it(make, message):
    with pytest.raises(ValueError, match="^" + re.escape(message)):
        make()


@pytest.mark.parametrize(("lat", "lon", "max_lat", "ok"), [
    (47.4, 8.5, 90.0, True), (-35.36, 149.16, 90.0, True), (90.0, -180.0, 90.0, True),
    (90.000001, 0.0, 90.0, False), (0.0, 180.5, 90.0, False), (-85.0, 0.0, 85.0, True),
    (85.1, 0.0, 85.0, False), (float("nan"), 0.0, 90.0, False), (0.0, float("inf"), 90.0, False),
])
def test_lat_lon_bounds(lat, lon, max_lat, ok):
    assert lat_lon_in_range(lat, lon, max_abs_lat_deg=max_lat) is ok


def test_sitl_area_origin_uses_the_bounds():
    assert parse_area_origin("-35.3634863,149.1649546,584") == (-35.3634863, 149.1649546, 584.0)
    for bad in ("86,0,0", "0,181,0", "nan,0,0", "0,0,nan", "0,0,9001"):
        with pytest.raises(ValueError, match=r"^--area-origin .*: need \|lat\| <= 85"):
            parse_area_origin(bad)
