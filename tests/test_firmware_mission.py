"""``mav-sat mission`` on real firmware: 2 real vehicles x 2 episodes on PX4 SIH and on ArduCopter.

Everything runs as a user runs it (``run_firmware_mission``, the code behind ``mav-sat mission
--firmware px4-sih|arducopter``): one network namespace holding two autopilots (test instance
numbers), the world (``python -m mav_sat.sitl.realworld``) and two ``mav-sat fly`` processes, each on its
autopilot's companion link, its own ranging link and the swarm link. The assertions are on what
the autopilots themselves reported to the world (truth record, outside-area count, separation),
and on every process and work folder being gone afterwards. The mission bounds every wait
itself (boot, readiness, episodes, landing); pytest's 600 s timeout is the outer bound.

Why F >= 0.3 x the simulator's: both real stacks run about one decision behind the lattice
(arrival error p50 ~2 m on 3 m moves against R0 = 5 m), and a team's F per episode is then
nearly all or nothing: it finds the rogue drones and keeps them, or its path drifts off the
policy's and it misses them (the same episode flew 0 and 29 of the simulator's 35). Measured on
these two episodes (load 9-15): ratios 0.74, 0.46 (PX4 SIH), 0.48 (ArduCopter) with the runner's
resnap distance of 5 m; 0.16 with the fake's 2 m. So two episodes can only tell a working mission
from a broken one (a start, clock mapping or ranging path that fails leaves F to chance); the
ratios on 6 episodes with 4 vehicles are in results/mission_firmware.md.
"""

from __future__ import annotations

import os
import subprocess

import pytest
from firmware_fixtures import instances, missing_reason

from mav_sat.experiments.harness.firmware import find_firmware
from mav_sat.experiments.harness.mission import FirmwareMissionConfig, run_firmware_mission
from mav_sat.experiments.harness.netns import namespaces_unavailable

pytestmark = pytest.mark.firmware

POLICY = os.path.join(os.path.dirname(__file__), "..", "policies", "n2_d.npz")
MIN_RATIO = 0.3


@pytest.mark.parametrize("stack", ["px4-sih", "arducopter"])
def test_two_real_vehicles_fly_two_episodes_inside_the_area_apart(stack, tmp_path):
    if find_firmware(stack)[0] is None or namespaces_unavailable():
        pytest.skip(f"real-firmware tests: {missing_reason()}")
    with instances.take(2) as (base, _):
        res = run_firmware_mission(FirmwareMissionConfig(
            vehicles=2, policy=POLICY, stack=stack, episodes=2, seed=12345, instance_base=base,
            workdir=str(tmp_path)))
    detail = {k: res[k] for k in ("per_episode", "note", "exit_codes", "arrival_error_m", "outside_area_max_m",
                                  "min_separation_m", "wall_time_s", "load_start")}
    assert res["episodes_flown"] == 2, detail
    assert res["ratio"] >= MIN_RATIO, detail
    # truth from the autopilots' own reports: all of them inside the area, the vehicles apart
    world = res["world"]
    assert all(v["positions"] > 500 for v in world["vehicles"]), world["vehicles"]
    assert res["outside_area_samples"] == 0, detail
    assert res["min_separation_m"] is not None and res["min_separation_m"] >= 2.0, detail
    assert res["handler_exceptions"] == 0
    # the LiDAR returns came in on each companion's ranging link and were tracked
    for c in res["controllers"]:
        assert c is not None and c["steps_flown"] == 2 * 30 and c["exit_code"] == 0, c
        assert c["tracker_births"] >= 1, c
    assert all(s["ranging_sent"] > 0 for s in world["vehicles"])
    # everything stopped, the autopilots' work folders deleted
    assert set(res["exit_codes"]) == {"world", "fly0", "fly1"}
    assert not any(p.name.startswith("autopilot") for p in tmp_path.iterdir())
    ps = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True, check=True).stdout
    assert str(tmp_path) not in ps
