"""The autopilots' own logs made by real firmware: a short flight on each stack, and a 2-vehicle mission
that keeps both logs and merges them into its recording (``mav-sat mission --keep-logs DIR --save``).

The short flight is the checked-in samples' recipe (``mav_sat.flightlog.samples``): its log is read,
trimmed, read again (the trimmed copy must tell the readers the same), and merged into the controller's
recording. The mission's logs are aligned against the world's truth of each vehicle, the fit that a lone
controller's recording cannot give.
"""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
from firmware_fixtures import instances, missing_reason

from mav_sat.cli import main
from mav_sat.experiments.harness.firmware import find_firmware
from mav_sat.experiments.harness.netns import namespaces_unavailable
from mav_sat.flightlog import read_flight_log

pytestmark = pytest.mark.firmware
pytest.importorskip("rerun")
pytest.importorskip("pyulog")

POLICY_N2 = os.path.join(os.path.dirname(__file__), "..", "policies", "n2_d.npz")
ORIGIN_ARG = "47.397742,8.545594,488.0"


def _need(stack):
    if find_firmware(stack)[0] is None or namespaces_unavailable():
        pytest.skip(f"real-firmware tests: {missing_reason()}")


@pytest.mark.parametrize("stack", ["px4-sih", "arducopter"])
def test_a_short_real_flight_logs_what_the_readers_need_and_the_trimmed_copy_says_the_same(stack, tmp_path, capsys):
    from mav_sat.flightlog.samples import fly_sample, trim_dataflash, trim_ulog

    _need(stack)
    with instances.take() as (number,):
        s = fly_sample(stack, tmp_path, number, steps=4)
    assert s.fly_exit_code == 0, (tmp_path / "fly.log").read_text()[-2000:]
    full = read_flight_log(s.log)
    trimmed_path = (trim_ulog if stack == "px4-sih" else trim_dataflash)(s.log, tmp_path / f"trim{s.log.suffix}")
    assert trimmed_path.stat().st_size < 1_000_000 < s.log.stat().st_size or s.log.stat().st_size < 1_000_000
    trim = read_flight_log(trimmed_path)
    assert full.sysid == trim.sysid == 1
    assert [(e.t_s, e.text) for e in full.modes] == [(e.t_s, e.text) for e in trim.modes]
    assert [(e.t_s, e.kind) for e in full.arming] == [(e.t_s, e.kind) for e in trim.arming]
    assert len(full.armed_spans()) == 1
    np.testing.assert_array_equal(full.setpoint_receipts, trim.setpoint_receipts)
    np.testing.assert_array_equal(full.setpoints.t_s, trim.setpoints.t_s)
    assert full.boot_utc_s == trim.boot_utc_s and full.ekf_origin == trim.ekf_origin
    # thinned to 10 Hz, the estimate is the same track (within what 0.1 s at the flight's speed moves)
    t = trim.position.t_s[(trim.position.t_s > full.armed_spans()[0][0])]
    for name in ("lat_deg", "lon_deg"):
        d = np.abs(full.position.at(t, name) - trim.position.at(t, name)) * 111_000.0
        assert np.nanmax(d) < 0.6, (name, np.nanmax(d))
    code = main(["log", str(s.recording), "--log", str(trimmed_path), "--area-origin", ORIGIN_ARG, "--area-m", "50,50",
                 "--out", str(tmp_path / "merged.rrd"), "--json"])
    assert code == 0
    al = json.loads(capsys.readouterr().out)["alignment"]["uav_0"]
    # The last decision of a --steps flight is recorded, but the return home can replace its setpoint
    # before the autopilot gets it (seen on PX4 SIH with --steps 4: the autopilot's next setpoint was
    # home); every other one must arrive, at the place the controller recorded.
    assert al["setpoints_sent"] == 4 and al["setpoints_matched"] >= 3, al
    # where each arrived is checked; how long it took is the live host's speed (a loaded host delays a
    # send), so it is printed, not asserted (the fast tier bounds it on the checked-in samples)
    assert al["setpoint_offset_m"]["max"] < 0.5, al
    print(f"\n{stack}: setpoint latency {al['setpoint_latency_s']}")


@pytest.mark.parametrize("stack", ["px4-sih", "arducopter"])
def test_a_two_vehicle_mission_keeps_both_logs_and_merges_them_on_the_worlds_timeline(stack, tmp_path):
    from mav_sat.experiments.harness.mission import FirmwareMissionConfig, run_firmware_mission
    from mav_sat.viz import read_recording, verify_recording

    _need(stack)
    rec, logs = tmp_path / "flight.rrd", tmp_path / "logs"
    with instances.take(2) as (base, _):
        res = run_firmware_mission(FirmwareMissionConfig(
            vehicles=2, policy=POLICY_N2, stack=stack, episodes=1, seed=12345, instance_base=base,
            workdir=str(tmp_path / "work"), record=str(rec), keep_logs=str(logs)))
    # Whether the episode is flown to its end is test_firmware_mission's question (on a starved host a
    # PX4 goes to AUTO_RTL on offboard loss and its controller stops, exit 3); here: the logs are kept,
    # merged and aligned whatever happened, and they say why a controller stopped.
    detail = {k: res[k] for k in ("note", "exit_codes", "per_episode", "load_start", "load_end")}
    suffix = ".ulg" if stack == "px4-sih" else ".bin"
    assert sorted(res["flight_logs"]) == ["uav_0", "uav_1"], detail
    assert all(p.endswith(suffix) and os.path.getsize(p) > 100_000 for p in res["flight_logs"].values())
    merged = res["flight_logs_merged"]
    assert "error" not in merged, merged
    for a, al in merged["alignment"].items():
        # the log's estimate against the world's truth (the same autopilot's telemetry) at every step flown
        assert al["residual_m"]["n"] >= 5 and al["residual_m"]["p99"] < 0.5, (a, al, detail)
        assert abs(al["offset_s"]) <= 0.2, (a, al)
        assert al["setpoints_matched"] >= al["setpoints_sent"] - 1 >= 4, (a, al)
    verify_recording(rec)
    data = read_recording(rec)
    assert data.n_blueprints == 1
    assert {"/map/autopilot/uav_0/estimate", "/map/autopilot/uav_1/estimate", "/map/agents/uav_1",
            "/autopilot/uav_1/estimate_vs_truth_m"} <= data.entity_paths
    figs_json = [p for p in merged["figures_files"] if p.endswith(".json")][0]
    figs = json.loads(open(figs_json).read())["vehicles"]
    companion_modes = {"OFFBOARD", "GUIDED", "AUTO_TAKEOFF", "AUTO_LOITER", "AUTO_LAND", "LAND"}
    for i, (a, b) in enumerate((("uav_0", "uav_1"), ("uav_1", "uav_0"))):
        d = figs[a]["min_distance_to_peers_m"][b]
        assert d is not None and d > 1.0, figs[a]
        assert figs[a]["min_distance_to_sides_m"]["any"] is not None
        if res["exit_codes"][f"fly{i}"] == 3:  # someone else took the vehicle: its own log says who
            assert figs[a]["failsafes"] or set(figs[a]["time_in_mode_s"]) - companion_modes, (figs[a], detail)
        if stack == "px4-sih":
            # PX4 goes to its offboard-loss failsafe after COM_OF_LOSS_T (1 s) without a setpoint, and only
            # then: the largest gap the log shows (its logger samples at most every 0.1 s) says whether it did
            lost = [e for e in figs[a]["failsafes"] if "offboard_control_signal_lost" in e["text"]]
            gap = figs[a]["setpoint_interval_s"]["max"]
            assert gap >= 0.95 if lost else gap < 1.1, (a, gap, figs[a]["failsafes"])
    # the workdirs of the autopilots are gone; their logs are kept
    assert not any(p.name.startswith("autopilot") for p in (tmp_path / "work").iterdir())
