"""The world over real MAVLink: episode protocol, ground truth, ranging and the swarm hub.

Two ArduPilot-persona vehicles hold still at the agent start (25, 25), each at its altitude
layer (10 m and 12 m). Episode 0's
target 0 flies from (0, 27) to its POI (21, 27) and hovers 4.47 m from them, so it is
detected from t = 21 s (F = 10), and the ranging sensor sees it at bearing 296.6 degrees
(sector 59) and 447 cm.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from mav_sat.learning.episodes import load_episodes_file
from mav_sat.learning.rewards import detection_matrix, global_reward
from mav_sat.learning.scenario import Scenario, target_positions
from mav_sat.sitl.testing import MavClient, SitlProcess

pytestmark = pytest.mark.integration

EPISODES = [
    {"targets": [{"start": [0, 27], "poi": [21, 27]}, {"start": [50, 4], "poi": [29, 21]}]},
    {"targets": [{"start": [0, 10], "poi": [20, 20]}, {"start": [50, 40], "poi": [30, 30]}]},
]


def _takeoff_guided(c: MavClient, sysid: int, alt_m: float = 10.0) -> None:
    c.wait("HEARTBEAT", timeout_s=5, sysid=sysid)
    c.request_streams(sysid)  # a stock ArduCopter streams only HEARTBEAT
    assert c.command(sysid, 176, 1, 4) == 0
    assert c.command(sysid, 400, 1) == 0
    assert c.command(sysid, 22, 0, 0, 0, 0, 0, 0, alt_m) == 0


def _named(c: MavClient, name: str, sysid: int, cond=None, timeout_s: float = 10.0):
    return c.wait("NAMED_VALUE_INT", lambda m: m.name == name and m.get_srcComponent() == 191
                  and (cond is None or cond(m)), timeout_s, sysid=sysid)


def test_episode_protocol_truth_ranging_and_swarm(tmp_path):
    ep_file = tmp_path / "episodes.json"
    ep_file.write_text(json.dumps(EPISODES))
    truth = tmp_path / "truth.jsonl"
    with SitlProcess(["--vehicles", "2", "--persona", "ardupilot", "--speedup", "20", "--episodes-file",
                      str(ep_file), "--truth", str(truth), "--exit-when-done", "--hub-positions",
                      "--horizontal-separation-m", "0"],  # both vehicles stay over their home, the start cell
                     log_path=tmp_path / "sitl.log") as s:
        c1, c2 = MavClient(s.ports.offboard_base), MavClient(s.ports.offboard_base + 1)
        comp0 = MavClient(s.ports.swarm_base, sysid=1, compid=191)  # companion of vehicle 0 on the swarm
        comp1 = MavClient(s.ports.swarm_base + 1, sysid=2, compid=191)
        try:
            _takeoff_guided(c1, 1)
            _takeoff_guided(c2, 2, 12.0)  # vehicle 1's altitude layer: 10 m + 2 m
            start = _named(c1, "EP_START", 1, lambda m: m.value == 0, 15)
            assert start.time_boot_ms % 1000 == 0
            _named(c2, "EP_START", 2, lambda m: m.value == 0 and m.time_boot_ms == start.time_boot_ms)
            # the team command, as a ground station sends it on the swarm link: the same start in
            # UNIX time, which SYSTEM_TIME maps onto the vehicle's boot clock
            team = comp0.wait("COMMAND_INT", lambda m: m.command == 31010 and m.param1 == 0, 5)
            assert (team.get_srcSystem(), team.target_system, team.frame, team.param2) == (255, 0, 2, 0.0)
            st = c1.wait("SYSTEM_TIME", lambda m: m.time_unix_usec > 0, 5, sysid=1)
            unix_minus_boot = st.time_unix_usec / 1e6 - st.time_boot_ms / 1000
            assert team.x + team.y / 1e6 - unix_minus_boot == pytest.approx(start.time_boot_ms / 1000, abs=2e-3)
            # the swarm: companion 0 gets vehicle 1's position (sysid 2), never its own vehicle's
            comp0.drain()
            g = comp0.wait("GLOBAL_POSITION_INT", timeout_s=3)
            assert g.get_srcSystem() == 2 and g.get_srcComponent() == 1
            assert abs(g.relative_alt / 1000 - 12.0) < 0.2  # vehicle 1's layer
            for _ in range(20):
                assert comp0.wait("GLOBAL_POSITION_INT", timeout_s=3).get_srcSystem() == 2
            _named(comp0, "EP_START", 1, lambda m: m.value == 0)
            # a companion's traffic report is relayed, unchanged, to the other companions
            # comp1 (udpin) answers the address it last heard from: the hub
            comp1.wait("GLOBAL_POSITION_INT", timeout_s=3)
            comp1.mav.adsb_vehicle_send(0xABCDEF, 473980000, 85460000, 0, 498000, 90, 100, 0, b"TGT0", 14, 1,
                                        0x3, 0)
            a = comp0.wait("ADSB_VEHICLE", timeout_s=3)
            assert a.ICAO_address == 0xABCDEF and a.get_srcSystem() == 2 and a.callsign == "TGT0"
            # ranging: from t = 21.5 s of the episode target 0 hovers at (21, 27)
            t_obs = start.time_boot_ms * 1000 + 22_000_000
            od = c1.wait("OBSTACLE_DISTANCE", lambda m: m.time_usec >= t_obs, 10, sysid=1)
            assert od.get_srcComponent() == 158
            assert (od.frame, od.increment, od.increment_f, od.angle_offset) == (1, 0, 5.0, 0.0)
            assert (od.min_distance, od.max_distance) == (10, 500)
            hits = {i: d for i, d in enumerate(od.distances) if d <= 500}
            assert list(hits) == [59], hits
            assert abs(hits[59] - 447) <= 3
            _named(c1, "EP_END", 1, lambda m: m.value == 0, 10)
            # the vehicles are still ready: episode 1 is scheduled at once, then "done" (-1)
            start1 = _named(c1, "EP_START", 1, lambda m: m.value == 1, 10)
            assert start1.time_boot_ms >= start.time_boot_ms + 31_000
            _named(c2, "EP_END", 2, lambda m: m.value == -1, 15)
        finally:
            for c in (c1, c2, comp0, comp1):
                c.close()
        code, out = s.wait(timeout_s=10)  # --exit-when-done: it ends by itself
    assert code == 0
    assert json.loads(out)["end_reason"] == "all episodes done"
    lines = [json.loads(x) for x in truth.read_text().splitlines()]
    assert lines[0]["type"] == "header"
    sc = Scenario(n_agents=2)
    eps = load_episodes_file(ep_file, sc)
    assert lines[0]["episodes"] == eps.to_json_obj()
    totals = []
    for e, t0 in enumerate([start.time_boot_ms, start1.time_boot_ms]):
        totals.append(_check_truth(lines, e, t0 / 1000, sc, eps))
    assert totals[0] == 10  # target 0 hovers 4.47 m away from t = 21 s: steps 21..30


def _check_truth(lines: list[dict], e: int, start_s: float, sc: Scenario, eps) -> int:
    """Recompute episode ``e``'s score from the logged positions with mav_sat.learning.rewards."""
    steps = [x for x in lines if x["type"] == "step" and x["episode"] == e]
    summary = [x for x in lines if x["type"] == "episode" and x["episode"] == e]
    assert [x["step"] for x in steps] == list(range(1, sc.horizon_steps + 1))
    cum = 0
    for x in steps:
        k = x["step"]
        assert x["sim_time_s"] == pytest.approx(start_s + k * sc.dt_s)
        tgt = target_positions(sc, eps.starts_m[e], eps.pois_m[e], k * sc.dt_s)
        np.testing.assert_allclose(x["targets_xy"], tgt, atol=1e-4)
        det = detection_matrix(np.array(x["vehicles_xy"]), tgt, sc.detection_radius_m)
        assert x["F_k"] == int(global_reward(det))
        assert x["detected"] == [bool(v) for v in det.any(axis=0)]
        cum += x["F_k"]
        assert x["F"] == cum
        for vx, vy in x["vehicles_xy"]:
            assert math.hypot(vx - 25, vy - 25) < 0.05
    assert summary[0]["F"] == cum
    return cum


def test_px4_readiness_needs_offboard_and_announcements_reach_the_gcs(tmp_path):
    """PX4 persona: armed and at the start cell in HOLD is not ready; in OFFBOARD it is."""
    with SitlProcess(["--vehicles", "1", "--persona", "px4", "--speedup", "10", "--flight-alt-m", "8",
                      "--ekf-origin-east-m", "0", "--ekf-origin-north-m", "0"],  # local NED (0, 0) = start
                     log_path=tmp_path / "sitl.log") as s:
        c = MavClient(s.ports.offboard_base)
        gcs = MavClient(s.ports.gcs)
        try:
            c.wait("HEARTBEAT", timeout_s=5, sysid=1)
            c.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 8.0, 9)
            c.wait("PARAM_VALUE", lambda m: abs(m.param_value - 8.0) < 1e-6, 3)
            assert c.command(1, 400, 1) == 0
            assert c.command(1, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan) == 0
            c.wait("HEARTBEAT", lambda m: m.custom_mode == 50593792 and m.system_status == 4, 10, sysid=1)
            with pytest.raises(TimeoutError):  # at the start cell and altitude, but in HOLD
                _named(c, "EP_START", 1, timeout_s=1.0)
            deadline = time.monotonic() + 10
            offboard = False
            while time.monotonic() < deadline:
                c.mav.set_position_target_local_ned_send(0, 1, 1, 1, 0x0DF8, 0, 0, -8.0, 0, 0, 0, 0, 0, 0, 0, 0)
                if not offboard:
                    offboard = c.command(1, 176, 1, 6, 0) == 0
                m = c.conn.recv_match(type="NAMED_VALUE_INT", blocking=True, timeout=0.05)
                if m is not None and m.name == "EP_START" and m.get_srcComponent() == 191:
                    break
            else:
                raise AssertionError("no EP_START while ready in OFFBOARD")
            assert offboard and m.value == 0
            g = gcs.wait("NAMED_VALUE_INT", lambda x: x.name == "EP_START", 3, sysid=1)
            assert g.time_boot_ms == m.time_boot_ms and g.get_srcComponent() == 191
        finally:
            c.close()
            gcs.close()
        code, _ = s.stop()
    assert code == 0
