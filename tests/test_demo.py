"""The README's demo end to end: a 4-vehicle mission in the sitl, recorded, read back.

One episode (the paper's Fig. 3) keeps it short. The merged recording must pass
``rerun rrd verify`` and carry, on one timeline, the sitl's ground truth (entity paths, one
point per scored step, F equal to the truth JSON lines), every controller's decisions, and
the simulator and P1 on the same episode.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from mav_sat.cli import main

pytest.importorskip("rerun")
SCALAR = "Scalars:scalars"


@pytest.mark.integration
def test_demo_flies_records_and_the_recording_matches_the_truth(tmp_path, capsys):
    from mav_sat.viz import read_recording, verify_recording

    out = tmp_path / "demo"
    code = main(["demo", "--seeded", "0", "--out", str(out), "--speedup", "5"])
    text = capsys.readouterr().out
    assert code == 0, text
    assert "Fig. 3" in text and "open it with:  rerun" in text
    rrd = out / "flight.rrd"
    verify_recording(rrd)
    data = read_recording(rrd)

    truth = [json.loads(line) for line in (out / "work" / "truth.jsonl").read_text().splitlines()]
    steps = [r for r in truth if r["type"] == "step"]
    episode = next(r for r in truth if r["type"] == "episode")
    assert len(steps) == 30 and episode["F"] == steps[-1]["F"]
    # issue 22: the team waits for the start in its slots, planned the horizontal separation (1.5 m)
    # apart whatever the layers (it stacked over the start cell, 0 m apart, before); the sitl's truth.
    # The vehicles trail their setpoints, the more so on a slow host (1.43 m under coverage.py):
    # the truth is held to the plan less a tracking margin of 0.5 m
    end = next(r for r in truth if r["type"] == "end")
    assert end["min_horizontal_by_state_m"]["scheduled"] >= 1.0, end

    paths = data.entity_paths
    expected = {"/score/F_step", "/score/F_total", "/map/area", "/map/poi_box"}
    expected |= {f"/map/agents/uav_{j}" for j in range(4)} | {f"/decisions/uav_{j}/q" for j in range(4)}
    expected |= {f"/map/targets/tgt_{i}" for i in range(2)}
    expected |= {"/sim/score/F_total", "/p1/score/F_total"}
    assert expected <= paths, sorted(expected - paths)

    k, f_step = data.series("/score/F_step", SCALAR)
    assert len(k) == 30  # one per scored step of the episode
    np.testing.assert_array_equal(f_step, [r["F_k"] for r in steps])
    _, f_total = data.series("/score/F_total", SCALAR)
    assert f_total[-1] == episode["F"]
    # the flight's line in the printed table is the sitl's ground truth
    row = next(line for line in text.splitlines() if line.startswith("Fig. 3"))
    assert int(row.split()[2]) == episode["F"]
