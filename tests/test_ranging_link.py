"""A ranging sensor on a link of its own (issue 22): its scans get the autopilot link's pose, yaw
and clock mapping, as scans on the autopilot link do.

Each test opens two real pymavlink links on loopback UDP, the autopilot's and the sensor's, as
``mav-sat fly --ranging udpin:...`` does; a pymavlink autopilot (component 1) sends SYSTEM_TIME,
ATTITUDE and GLOBAL_POSITION_INT on the first, a pymavlink sensor (component 158) sends
OBSTACLE_DISTANCE on the second: body-frame (FRD) or earth-fixed, stamped in UNIX time, in the
autopilot's boot clock, or in the sensor's own. Each return must land on the target's point of
the area frame."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from mav_sat.onboard.frames import AreaPlacement, GeodeticOrigin
from mav_sat.onboard.link.pymavlink_link import PymavlinkLink, mavlink2_connection
from mav_sat.onboard.link.scan_clock import ScanClock
from mav_sat.onboard.link.state import VehicleState
from mav_sat.onboard.ranging import MAV_FRAME_BODY_FRD, MAV_FRAME_LOCAL_NED, return_to_area
from mav_sat.sitl.testing import free_udp_port

ORIGIN = GeodeticOrigin(47.397742, 8.545594, 488.0)
PLACEMENT = AreaPlacement(ORIGIN)
UNIX0 = 1_765_000_000.0  # the autopilot's UNIX time at its boot time 100 s
VEHICLE_XY = (20.0, 30.0)  # area frame, m
TARGET_XY = (23.0, 30.0)  # 3 m east of the vehicle
YAW_EAST = math.pi / 2


class Bench:
    """The two links and the two senders."""

    def __init__(self, clock: str = "autopilot", separate: bool = True) -> None:
        ap_port, rg_port = free_udp_port(), free_udp_port()
        self.link = PymavlinkLink(f"udpin:127.0.0.1:{ap_port}", sysid=1)
        self.ranging = PymavlinkLink(f"udpin:127.0.0.1:{rg_port}", sysid=1)
        self.link.open()
        self.ranging.open()
        if separate:
            self.ranging.map_scans_with(self.link.state, clock)
        self.ap = mavlink2_connection(f"udpout:127.0.0.1:{ap_port}", 1, 1)
        self.sensor = mavlink2_connection(f"udpout:127.0.0.1:{rg_port}", 1, 158)

    def close(self) -> None:
        for c in (self.ap, self.sensor, self.link, self.ranging):
            c.close()

    def autopilot_at(self, boot_s: float, unix_time: bool = True) -> None:
        """The autopilot's telemetry at its boot time ``boot_s``: nose east, at VEHICLE_XY."""
        ms = int(round(boot_s * 1000))
        if unix_time:
            self.ap.mav.system_time_send(int((UNIX0 + boot_s - 100.0) * 1e6), ms)
        self.ap.mav.attitude_send(ms, 0.0, 0.0, YAW_EAST, 0.0, 0.0, 0.0)
        lat, lon, _ = PLACEMENT.area_to_geodetic(*VEHICLE_XY, 0.0)
        self.ap.mav.global_position_int_send(ms, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
                                             498000, 10000, 0, 0, 0, 9000)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            self.link.poll(0.05)
            if self.link.state.time_s is not None and self.link.state.time_s >= boot_s - 1e-9 and \
                    self.link.state.pose_at(boot_s) is not None and (
                    not unix_time or self.link.state.unix_minus_boot_s is not None):
                return
        raise AssertionError("the autopilot's telemetry did not arrive")

    def scan(self, time_usec: int, frame: int):
        """One OBSTACLE_DISTANCE with a return 3 m away in sector 0 (dead ahead in FRD, north
        in LOCAL_NED, so an earth-fixed scan puts it at sector 18, east)."""
        dist = [65535] * 72
        dist[0 if frame == MAV_FRAME_BODY_FRD else 18] = 300
        self.sensor.mav.obstacle_distance_send(time_usec, 0, dist, 0, 10, 500, 5.0, -2.5, frame)
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            scans = self.ranging.poll(0.05)
            if scans:
                (scan,) = scans
                return scan
        return None


def _target_of(scan) -> np.ndarray:
    """Where the scan's one return lands in the area frame, from the scan's own pose."""
    assert scan.pose is not None
    x, y, _ = PLACEMENT.geodetic_to_area(scan.pose[0], scan.pose[1], 0.0)
    (rng, bearing), = scan.returns
    return return_to_area((float(x), float(y)), rng, bearing)


@pytest.fixture
def bench(request):
    b = Bench(*getattr(request, "param", ("autopilot", True)))
    yield b
    b.close()


def test_a_body_frame_unix_stamped_scan_on_a_separate_link_lands_on_the_target(bench):
    """The issue's case: FRD bearings need the vehicle's yaw, a UNIX stamp the autopilot's UNIX
    time; both come from the autopilot link, at the scan's own time."""
    bench.autopilot_at(100.0)
    scan = bench.scan(int((UNIX0 + 0.25) * 1e6), MAV_FRAME_BODY_FRD)
    assert scan is not None, bench.ranging.state.dropped
    assert scan.time_s == pytest.approx(100.25)
    assert scan.pose is not None and scan.pose[3] == pytest.approx(YAW_EAST)
    np.testing.assert_allclose(_target_of(scan), TARGET_XY, atol=0.15)  # half a 5 deg sector at 3 m: 0.13 m


@pytest.mark.parametrize("bench", [("autopilot", False)], indirect=True)
def test_without_the_mapping_a_separate_link_drops_a_body_frame_scan(bench):
    """The bug it fixes: the sensor's link alone has no yaw (and no clock): a BODY_FRD scan is
    dropped there, a UNIX-stamped one gets no time."""
    bench.autopilot_at(100.0)
    assert bench.scan(int((UNIX0 + 0.25) * 1e6), MAV_FRAME_BODY_FRD) is None
    assert bench.ranging.state.dropped["scan_no_autopilot_time"] == 1


def test_an_earth_fixed_scan_in_the_autopilots_boot_clock_is_taken_as_it_is(bench):
    bench.autopilot_at(100.0)
    scan = bench.scan(100_000_000, MAV_FRAME_LOCAL_NED)
    assert scan is not None and scan.time_s == pytest.approx(100.0)
    np.testing.assert_allclose(_target_of(scan), TARGET_XY, atol=0.15)
    assert bench.link.state.time_s == pytest.approx(100.0)  # the sensor never moves the autopilot's clock


@pytest.mark.parametrize("bench", [("sensor", True)], indirect=True)
def test_the_sensors_own_boot_clock_is_mapped_onto_the_autopilots(bench):
    """A LiDAR that counts from its own power-up, 95 s after the autopilot's: its 5.0 s is the
    autopilot's 100.0 s; a later scan delayed on the way does not move the offset."""
    bench.autopilot_at(100.0)
    first = bench.scan(5_000_000, MAV_FRAME_BODY_FRD)
    assert first is not None and first.time_s == pytest.approx(100.0)
    np.testing.assert_allclose(_target_of(first), TARGET_XY, atol=0.15)
    bench.autopilot_at(100.5)
    # taken at the sensor's 5.1 s (the autopilot's 100.1 s) but read only at 100.5 s
    late = bench.scan(5_100_000, MAV_FRAME_BODY_FRD)
    assert late is not None and late.time_s == pytest.approx(100.1)
    assert bench.ranging.scan_clock.offset_s == pytest.approx(95.0)


@pytest.mark.parametrize("bench", [("autopilot", True)], indirect=True)
def test_a_unix_stamp_without_the_autopilots_unix_time_uses_this_computers_clock(bench):
    bench.autopilot_at(100.0, unix_time=False)
    now = time.time()
    scan = bench.scan(int((now - 0.2) * 1e6), MAV_FRAME_BODY_FRD)
    assert scan is not None
    after = time.time()
    # taken 0.2 s before it was sent: between 0.2 s and 0.2 s + the time to send and read it before now
    assert 100.0 - 0.2 - (after - now) - 1e-6 <= scan.time_s <= 100.0 - 0.2 + 1e-6
    assert bench.ranging.state.dropped["scan_time_unmapped"] == 1


def test_a_sensor_reboot_starts_the_offset_over():
    state = VehicleState(sysid=1)
    state.time_s = 100.0
    clock = ScanClock(state, "sensor")
    assert clock.map(5_000_000) == (pytest.approx(100.0), "sensor")
    state.time_s = 101.0
    assert clock.map(200_000) == (pytest.approx(101.0), "sensor")  # rebooted: 0.2 s is now 101.0 s
    with pytest.raises(ValueError, match="autopilot"):
        ScanClock(state, "gps")


def test_the_controller_maps_its_separate_ranging_links_scans_with_the_autopilot_link():
    from pathlib import Path

    from mav_sat.onboard.controller import ControllerConfig
    from mav_sat.onboard.controller.loop import FlightController
    from mav_sat.policy import load_policy

    policy = load_policy(Path(__file__).resolve().parent.parent / "policies" / "n4_d.npz")
    link = PymavlinkLink(f"udpin:127.0.0.1:{free_udp_port()}", sysid=1)
    ranging = PymavlinkLink(f"udpin:127.0.0.1:{free_udp_port()}", sysid=1)
    cfg = ControllerConfig(agent=0, swarm="none", start="now", ranging="udpin:127.0.0.1:1", ranging_clock="sensor")
    ctl = FlightController(cfg, policy, link, ranging_link=ranging)
    try:
        assert ranging.scan_clock.autopilot is link.state and ranging.scan_clock.clock == "sensor"
    finally:
        ctl.close()
