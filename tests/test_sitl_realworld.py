"""The world around real autopilots, without firmware: what it makes of an autopilot's reports, and
its command line's errors. (Flights on real firmware: tests/test_firmware_mission.py.)"""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from mav_sat.sitl.geodesy import AreaGeodesy
from mav_sat.sitl.realworld.cli import main
from mav_sat.sitl.realworld.telemetry import TelemetryVehicle

ORIGIN = (47.397742, 8.545594, 488.0)


def _msgs(sysid: int, comp: int, *encoded):
    """Each message packed by pymavlink and parsed back, as the world receives it."""
    enc = mavlink2.MAVLink(None, sysid, comp)
    out = []
    for m in encoded:
        parser = mavlink2.MAVLink(None, 0, 0)
        out.append(parser.parse_buffer(m.pack(enc))[0])
    return out


def _position(geo, x, y, alt, boot_ms):
    lat, lon, amsl = geo.to_geodetic(x, y, alt)
    enc = mavlink2.MAVLink(None, 1, 1)
    return enc.global_position_int_encode(boot_ms, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                          int(round(amsl * 1000)), int(round(alt * 1000)), 0, 0, 0, 0)


def test_reported_position_heading_mode_and_clock_in_the_area_frame():
    geo = AreaGeodesy(*ORIGIN)
    v = TelemetryVehicle(0, 1, (20.0, 15.0), geo)
    assert not v.known and v.time_s() == -math.inf
    enc = mavlink2.MAVLink(None, 1, 1)
    msgs = _msgs(1, 1, _position(geo, 12.0, 34.0, 10.0, 5000), _position(geo, 15.0, 34.0, 11.0, 6000),
                 enc.attitude_encode(6000, 0.0, 0.0, -math.pi / 2, 0, 0, 0),
                 enc.heartbeat_encode(2, 12, 128 | 1, 6 << 16, 4),  # PX4, armed, OFFBOARD
                 enc.extended_sys_state_encode(0, 2),
                 enc.system_time_encode(1_700_000_000_000_000, 6000))
    assert [v.take(m) for m in msgs] == [True, True, False, False, False, False]
    assert v.known and v.positions == 2
    assert v.x == pytest.approx(15.0, abs=0.02) and v.y == pytest.approx(34.0, abs=0.02) and v.alt == 11.0
    assert v.yaw_rad == pytest.approx(1.5 * math.pi)
    assert v.armed and v.offboard and v.airborne
    assert 6.0 <= v.time_s() < 7.0
    assert v.boot_of_unix(1_700_000_001.0) == pytest.approx(7.0)
    # between the two reports: interpolated on the autopilot's clock; after the last: not yet known
    x, y, alt = v.sample_at(5.5)
    assert x == pytest.approx(13.5, abs=0.02) and alt == pytest.approx(10.5)
    assert v.sample_at(6.5) is None


def test_ardupilot_guided_is_offboard_and_another_component_is_not_the_autopilot():
    geo = AreaGeodesy(*ORIGIN)
    v = TelemetryVehicle(1, 2, (0.0, 0.0), geo)
    enc = mavlink2.MAVLink(None, 2, 1)
    (hb,) = _msgs(2, 1, enc.heartbeat_encode(2, 3, 128 | 1, 4, 4))  # ArduPilot, armed, GUIDED
    v.take(hb)
    assert v.offboard and v.armed
    (hb_loiter,) = _msgs(2, 1, enc.heartbeat_encode(2, 3, 128 | 1, 5, 4))
    v.take(hb_loiter)
    assert not v.offboard
    (companion,) = _msgs(2, 192, _position(geo, 1.0, 1.0, 1.0, 1000))
    assert not v.take(companion) and not v.known  # only the autopilot's own reports count
    (no_fix,) = _msgs(2, 1, enc.global_position_int_encode(1000, 0, 0, 0, 0, 0, 0, 0, 0))
    assert not v.take(no_fix) and not v.known  # ArduPilot's (0, 0) before its EKF has an origin


@pytest.mark.parametrize("argv, says", [
    (["--firmware", "px4-sih", "--instances", "1,x"], "--instances must be comma-separated numbers"),
    (["--firmware", "px4-sih", "--instances", "10", "--vehicles", "1"], "the ground station's 14550 for 10"),
    (["--firmware", "px4-sih", "--instances", "12,52", "--vehicles", "2"], "two instances 40 apart"),
    (["--firmware", "arducopter", "--instances", "1,2", "--vehicles", "3"], "3 vehicles need 3 instance numbers"),
    (["--firmware", "arducopter", "--instances", "1", "--vehicles", "1", "--fault", "offboard:loss=0.1"],
     "only the ranging and swarm links"),
    (["--firmware", "arducopter", "--instances", "1", "--vehicles", "1", "--homes-m", "1;2"], "--homes-m must be"),
])
def test_bad_arguments_give_one_line_and_exit_2(argv, says, capsys):
    assert main([*argv, "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says in err[0], err


@pytest.mark.parametrize("exc", [ValueError("a bug's message"), KeyError("k")])
def test_a_bug_in_the_world_prints_its_traceback_and_exits_1(monkeypatch, capsys, exc):
    import mav_sat.sitl.realworld.cli as cli

    def broken(*_a, **_k):
        raise exc

    monkeypatch.setattr(cli, "sample_episodes", broken)
    assert main(["--firmware", "arducopter", "--instances", "1", "--vehicles", "1", "--episodes", "1"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "internal error" in err, err
