"""The checks before arming (``mav_sat.onboard.controller.preflight``), each on its own, without
sockets: what passes, what is refused, and that each refusal names its fix. The same refusals
through ``mav-sat fly`` against the sitl: tests/test_preflight_sitl.py; on real firmware:
tests/test_firmware_preflight.py."""

from __future__ import annotations

import math
import struct

import pytest
from link_doubles import ImmediateRequests

from mav_sat.errors import PreflightRefused
from mav_sat.onboard.controller import preflight as pf
from mav_sat.onboard.controller.config import ControllerConfig
from mav_sat.onboard.link.state import VehicleState, decode_param_value, encode_param_value

AREA = (50.0, 50.0)


# -- home near the area ----------------------------------------------------------------------
@pytest.mark.parametrize("home, want", [((25.0, 25.0), 0.0), ((0.0, 50.0), 0.0), ((-3.0, 10.0), 3.0),
                                        ((53.0, 54.0), 5.0), ((25.0, -5000.0), 5000.0)])
def test_home_distance_is_to_the_nearest_point_of_the_area(home, want):
    assert pf.home_distance_m(home, *AREA) == pytest.approx(want)


def test_a_home_5_km_from_the_area_is_refused_naming_the_origin():
    assert pf.check_home((25.0, 15.0), *AREA, 300.0) == ""
    assert pf.check_home((25.0, -290.0), *AREA, 300.0) == ""
    why = pf.check_home((25.0, -5000.0), *AREA, 300.0, "47.44,8.5456,488")
    assert "home is 5000 m from the search area" in why and "--area-origin 47.44,8.5456,488" in why
    assert "\n" not in why
    assert pf.check_home((math.nan, 0.0), *AREA, 300.0) != ""


@pytest.mark.parametrize("origin, words", [("0,0,100", "placeholder"), ("47.4,8.5,48800", "not a ground altitude"),
                                           ("47.4,8.5,-900", "not a ground altitude")])
def test_an_absurd_area_origin_is_refused_before_connecting(origin, words):
    with pytest.raises(ValueError, match=words):
        ControllerConfig(policy="p.npz", area_origin=origin)
    ControllerConfig(policy="p.npz", area_origin="-35.36,149.16,584")  # a real field


# -- position ------------------------------------------------------------------------------
def _standing(home_offset_m=0.0, t=20.0):
    s = VehicleState(sysid=1)
    s.time_s = t
    s.geodetic, s.geodetic_time_s = (47.4, 8.5, 500.0, 0.0), t
    s.ned, s.ned_time_s = (1.0, 2.0, 0.0), t
    s.home = (47.4 + home_offset_m / 6371000.0 * 180.0 / math.pi, 8.5, 500.0)
    s.landed_state = 1
    return s


def test_position_ready_needs_a_fix_a_fresh_ekf_position_and_a_home():
    assert pf.check_position(_standing()) == ""
    s = _standing()
    s.geodetic = None
    assert "no GLOBAL_POSITION_INT with a GPS fix" in pf.check_position(s)
    s = _standing()
    s.ned, s.home = None, None
    why = pf.check_position(s)
    assert "LOCAL_POSITION_NED (the EKF has no position)" in why and "HOME_POSITION" in why
    s = _standing()
    s.time_s = 30.0  # nothing new for 10 s
    assert "GLOBAL_POSITION_INT is 10.0 s old" in pf.check_position(s)
    # a home 40 m off (a pilot landed it elsewhere) is no refusal: both autopilots set home where
    # they arm, so the next flight's RTL returns to where it took off
    assert pf.check_position(_standing(home_offset_m=40.0)) == ""


# -- the autopilot's own failsafe for a lost companion -------------------------------------------
def test_px4_offboard_loss_must_return_or_land():
    good = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 3.0}
    assert pf.check_companion_failsafe("px4", good, 1, team=True) == ""
    stock = pf.check_companion_failsafe("px4", {**good, "COM_OBL_RC_ACT": 0.0}, 1, team=False)
    assert "COM_OBL_RC_ACT is 0 (Position mode)" in stock and "set COM_OF_LOSS_T 1, COM_OBL_RC_ACT 3" in stock
    assert "--set-failsafe-params" in stock and "\n" not in stock
    assert "Hold" in pf.check_companion_failsafe("px4", {**good, "COM_OBL_RC_ACT": 5.0}, 1, team=False)
    land = {**good, "COM_OBL_RC_ACT": 4.0}
    assert pf.check_companion_failsafe("px4", land, 1, team=False) == ""  # a lone vehicle may land
    assert "a team needs Return" in pf.check_companion_failsafe("px4", land, 1, team=True)
    assert "COM_OF_LOSS_T is 30 s" in pf.check_companion_failsafe("px4", {**good, "COM_OF_LOSS_T": 30.0}, 1, False)
    assert "did not report COM_OBL_RC_ACT" in pf.check_companion_failsafe("px4", {"COM_OF_LOSS_T": 1.0}, 1, False)


def test_arducopter_gcs_failsafe_must_watch_the_companions_heartbeat():
    good = {"FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 5.0, "SYSID_MYGCS": 3.0}
    assert pf.check_companion_failsafe("ardupilot", good, 3, team=True) == ""
    stock = pf.check_companion_failsafe("ardupilot", {**good, "FS_GCS_ENABLE": 0.0, "SYSID_MYGCS": 255.0}, 3, False)
    assert "FS_GCS_ENABLE is 0 (disabled)" in stock and "SYSID_MYGCS is 255, not the companion's system id 3" in stock
    assert "set FS_GCS_ENABLE 1, FS_GCS_TIMEOUT 5, SYSID_MYGCS 3" in stock
    land = {**good, "FS_GCS_ENABLE": 5.0}
    assert pf.check_companion_failsafe("ardupilot", land, 3, team=False) == ""
    assert "a team needs a return" in pf.check_companion_failsafe("ardupilot", land, 3, team=True)
    assert "FS_GCS_TIMEOUT is 60 s" in pf.check_companion_failsafe("ardupilot", {**good, "FS_GCS_TIMEOUT": 60.0},
                                                                   3, False)


# -- RTL altitude at the layer -------------------------------------------------------------
def test_rtl_altitude_must_be_the_agents_layer():
    assert pf.check_rtl_altitude("px4", {"RTL_RETURN_ALT": 14.2}, 14.0) == ""
    why = pf.check_rtl_altitude("px4", {"RTL_RETURN_ALT": 60.0}, 14.0)
    assert "RTL_RETURN_ALT is 60 m, not this agent's layer 14 m" in why and "set RTL_RETURN_ALT 14" in why
    assert pf.check_rtl_altitude("ardupilot", {"RTL_ALT": 1400.0}, 14.0) == ""
    why = pf.check_rtl_altitude("ardupilot", {"RTL_ALT": 1500.0}, 12.0)
    assert "RTL_ALT is 15 m, not this agent's layer 12 m" in why and "set RTL_ALT 1200 cm" in why
    # two agents of a team with their layers 2 m apart cannot both pass with one RTL altitude
    assert sum(pf.check_rtl_altitude("px4", {"RTL_RETURN_ALT": 11.0}, layer) == "" for layer in (10.0, 12.0)) <= 1


@pytest.mark.parametrize("flavour", ["px4", "ardupilot"])
@pytest.mark.parametrize("layer", [10.0, 12.0, 19.0])
def test_the_parameters_set_on_request_pass_every_parameter_check(flavour, layer):
    values = pf.failsafe_params(flavour, layer, 2)
    assert set(pf.param_names(flavour)) <= set(values) | {"RTL_DESCEND_ALT"}
    assert pf.check_companion_failsafe(flavour, values, 2, team=True) == ""
    assert pf.check_rtl_altitude(flavour, values, layer) == ""


# -- parameter encoding ------------------------------------------------------------------------
def test_px4_integers_travel_bytewise_and_ardupilots_cast():
    wire = struct.unpack("<f", struct.pack("<i", 3))[0]  # a denormal: PX4's INT32 3
    assert decode_param_value(wire, 6, bytewise=True) == 3.0
    assert encode_param_value(3.0, 6, bytewise=True) == wire
    assert decode_param_value(3.0, 2, bytewise=False) == 3.0  # ArduPilot's INT8 3
    assert decode_param_value(12.5, 9, bytewise=True) == 12.5  # REAL32 is the float itself
    for v in (-7, 0, 1, 255, 100000):
        assert decode_param_value(encode_param_value(v, 6, True), 6, True) == v


def test_the_sitl_encodes_parameters_as_the_controller_decodes_them():
    from mav_sat.sitl.personas.base import param_from_wire, param_to_wire

    for mav_type in (2, 4, 6, 9):
        for bytewise in (True, False):
            v = 5.0
            assert decode_param_value(param_to_wire(v, mav_type, bytewise), mav_type, bytewise) == v
            assert param_from_wire(encode_param_value(v, mav_type, bytewise), mav_type, bytewise) == v


# -- run_checks over a controller ------------------------------------------------------------------
class _Link(ImmediateRequests):
    """The link surface run_checks uses: state, flavour, companion id, parameters."""

    def __init__(self, flavour, params):
        self.flavour, self.params = flavour, dict(params)
        self.state = _standing()
        self.companion_sysid = 1
        self.calls: list[str] = []

    def read_params(self, names, timeout_s=3.0):
        self.calls.append("read")
        return {n: self.params[n] for n in names if n in self.params}

    def set_params(self, values, timeout_s=3.0):
        self.calls.append("set")
        self.params.update(values)


class _Ctl:
    def __init__(self, link, **cfg):
        from collections import Counter

        from mav_sat.learning.scenario import Scenario
        from mav_sat.onboard.frames import AreaPlacement, GeodeticOrigin

        self.cfg = ControllerConfig(policy="p.npz", swarm="none", start="now", **cfg)
        self.link, self.sc, self.stats = link, Scenario(n_agents=4), Counter()
        self.placement = AreaPlacement(GeodeticOrigin(47.4, 8.5, 500.0), home_area_m=(25.0, 15.0))


def test_run_checks_refuses_in_one_line_with_every_failed_check_and_sets_nothing_by_default():
    link = _Link("px4", {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "RTL_RETURN_ALT": 60.0})
    with pytest.raises(PreflightRefused) as exc:
        pf.run_checks(_Ctl(link))
    msg = str(exc.value)
    assert msg.startswith("vehicle 1: not armed, pre-flight check refused: ") and "\n" not in msg
    assert "COM_OBL_RC_ACT is 0" in msg and "RTL_RETURN_ALT is 60 m" in msg
    assert link.calls == ["read"] and exc.value.exit_code == 5


def test_set_failsafe_params_sets_them_then_reads_them_back():
    link = _Link("ardupilot", {"FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0, "SYSID_MYGCS": 255.0, "RTL_ALT": 1500.0})
    pf.run_checks(_Ctl(link, set_failsafe_params=True, altitude_m=12.0))
    assert link.calls == ["set", "read"]
    assert link.params == {"FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 5.0, "SYSID_MYGCS": 1.0, "RTL_ALT": 1200.0}


def test_a_vehicle_far_from_the_area_is_refused_before_any_parameter_is_touched():
    link = _Link("px4", {})
    ctl = _Ctl(link, set_failsafe_params=True)
    ctl.placement = type(ctl.placement)(ctl.placement.origin, home_area_m=(25.0, -5000.0))
    with pytest.raises(PreflightRefused, match="home is 5000 m from the search area"):
        pf.run_checks(ctl)
    assert link.calls == []


@pytest.mark.parametrize("stack, flavour", [("px4-sih", "px4"), ("arducopter", "ardupilot")])
def test_a_firmware_mission_gives_every_vehicle_its_own_rtl_layer_and_a_return_on_companion_loss(stack, flavour):
    from mav_sat.experiments.harness.mission.real import vehicle_params

    rtl = "RTL_RETURN_ALT" if flavour == "px4" else "RTL_ALT"
    team = [vehicle_params(stack, i, 10.0 + 3.0 * i) for i in range(4)]
    assert len({p[rtl] for p in team}) == 4
    for i, p in enumerate(team):
        assert pf.check_companion_failsafe(flavour, p, i + 1, team=True) == ""
        assert pf.check_rtl_altitude(flavour, p, 10.0 + 3.0 * i) == ""
    assert vehicle_params(stack, 0, 10.0, ((rtl, 5.0),))[rtl] == 5.0  # a user's value wins
