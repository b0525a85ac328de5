"""rerun recordings (mav_sat.viz): written, verified by rerun's own CLI, read back and checked
against the simulator, P1 and a real sitl's ground-truth JSON; nothing written unless asked."""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rerun")

from mav_sat.learning.episodes import fig3_episode, save_episodes_file  # noqa: E402
from mav_sat.learning.features import known_targets, team_features  # noqa: E402
from mav_sat.policy import load_policy  # noqa: E402
from mav_sat.viz import (  # noqa: E402
    RecordingOptions,
    add_recording_args,
    global_step,
    merge_recordings,
    options_from_args,
    read_recording,
    record_greedy_episodes,
    record_optimal_episodes,
    record_truth_jsonl,
    start,
    verify_recording,
)
from mav_sat.viz.geometry import CHI2_2DOF_95, covariance_ellipse_xy  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "policies" / "n4_d.npz"
SCALAR = "Scalars:scalars"


@pytest.fixture(scope="module")
def fig3(tmp_path_factory):
    """The Fig. 3 episode recorded from the simulator (N=4 D policy) and P1, in one .rrd."""
    from mav_sat.learning.training import greedy_scores

    policy = load_policy(POLICY)
    sc = policy.scenario
    ep = fig3_episode()
    path = tmp_path_factory.mktemp("viz") / "fig3.rrd"
    rec = start(RecordingOptions(save_path=path, recording_id="fig3-test"))
    assert rec is not None
    with rec:
        f_rec = record_greedy_episodes(rec, policy, ep)
        res = record_optimal_episodes(rec, sc, ep, method="dp")
    f, pos, act, det = greedy_scores(sc, policy.coder, policy.weights, ep.trajectories(sc), policy.empty_distance_m,
                                     record=True)
    return {"path": path, "policy": policy, "sc": sc, "ep": ep, "f": f, "f_rec": f_rec, "pos": pos, "act": act,
            "det": det, "p1": res, "data": read_recording(path)}


def test_fig3_recording_passes_rerun_verify(fig3):
    verify_recording(fig3["path"])
    data = fig3["data"]
    assert (data.application_id, data.recording_id) == ("mav_sat", "fig3-test")
    assert data.n_blueprints >= 1  # the layout travels inside the recording


def test_fig3_entity_paths(fig3):
    paths = fig3["data"].entity_paths
    n, m = fig3["sc"].n_agents, fig3["sc"].n_targets
    for label in ("sim", "p1"):
        expected = {f"/{label}/map", f"/{label}/map/area", f"/{label}/map/poi_box", f"/{label}/map/detections",
                    f"/{label}/score/F_step", f"/{label}/score/F_total"}
        for j in range(n):
            a = f"/{label}/map/agents/uav_{j}"
            expected |= {a, f"{a}/trail", f"{a}/detection_radius", f"/{label}/map/setpoints/uav_{j}",
                         f"/{label}/decisions/uav_{j}/action", f"/{label}/decisions/uav_{j}/log"}
        for i in range(m):
            expected |= {f"/{label}/map/targets/tgt_{i}", f"/{label}/map/targets/tgt_{i}/trail"}
        assert expected <= paths, sorted(expected - paths)
    assert {f"/sim/decisions/uav_{j}/q" for j in range(n)} <= paths
    assert not any(p.startswith("/p1/decisions/") and p.endswith("/q") for p in paths)  # P1 has no Q


def test_fig3_steps_and_f_match_the_simulator(fig3):
    data, sc, det, f = fig3["data"], fig3["sc"], fig3["det"][0], fig3["f"]
    t = sc.horizon_steps
    f_k = det.any(axis=1).sum(axis=1)  # (T+1,) targets detected at each step
    steps, f_step = data.series("/sim/score/F_step", SCALAR)
    assert steps.tolist() == list(range(1, t + 1))  # one per scored step
    np.testing.assert_array_equal(f_step, f_k[1:])
    steps, f_total = data.series("/sim/score/F_total", SCALAR)
    assert steps.tolist() == list(range(0, t + 1))
    np.testing.assert_array_equal(f_total, np.concatenate([[0], np.cumsum(f_k[1:])]))
    assert f_total[-1] == f[0] == fig3["f_rec"][0]
    np.testing.assert_allclose(data.sim_times("/sim/score/F_total", SCALAR), np.arange(t + 1) * sc.dt_s)
    for k in (0, 11, t):  # ground-truth positions as simulated
        for j in range(sc.n_agents):
            got = data.latest_at(f"/sim/map/agents/uav_{j}", "Points2D:positions", k)
            np.testing.assert_allclose(got[0], fig3["pos"][0, k, j])


def test_fig3_q_values_are_the_policys_and_give_its_actions(fig3):
    data, sc, policy = fig3["data"], fig3["sc"], fig3["policy"]
    pos, act, det, traj = fig3["pos"][0], fig3["act"][0], fig3["det"][0], fig3["ep"].trajectories(sc)[0]
    for k in (0, 10, sc.horizon_steps - 1):
        feats = team_features(pos[k], traj[k], known_targets(det[k], sc.share_detections), policy.empty_distance_m)
        for j in range(sc.n_agents):
            q_logged = data.tensor_at(f"/sim/decisions/uav_{j}/q", "BarChart:values", k)
            q = policy.q_values(j, feats[j])
            np.testing.assert_allclose(q_logged, q, rtol=0, atol=1e-12)
            assert policy.greedy_action(j, feats[j]) == act[k, j]
            a_logged = data.latest_at(f"/sim/decisions/uav_{j}/action", SCALAR, k)
            assert a_logged == [float(act[k, j])]


def test_p1_recorded_beside_with_its_score(fig3):
    res = fig3["p1"]
    steps, f_total = fig3["data"].series("/p1/score/F_total", SCALAR)
    assert steps.tolist() == list(range(fig3["sc"].horizon_steps + 1))
    assert f_total[-1] == res.per_episode_f[0] == 43
    assert f_total[-1] >= fig3["f"][0]  # P1 is an upper bound on the greedy team


def test_truth_jsonl_of_a_real_sitl_is_recorded_step_for_step(tmp_path):
    """A real sitl (no controllers: its vehicles sit at the start) writes ground truth; the
    recording made from it carries the same steps, times and F."""
    from mav_sat.sitl.testing import SitlProcess

    sc = load_policy(POLICY).scenario
    ep_file = tmp_path / "fig3.json"
    save_episodes_file(ep_file, fig3_episode())
    truth = tmp_path / "truth.jsonl"
    args = ["--vehicles", str(sc.n_agents), "--episodes-file", str(ep_file), "--truth", str(truth), "--speedup", "0",
            "--no-start-when-ready", "--autostart-delay-s", "0", "--exit-when-done"]
    with SitlProcess(args, log_path=tmp_path / "sitl.log") as s:
        code, _ = s.wait(30.0)
    assert code == 0, (tmp_path / "sitl.log").read_text()[-2000:]
    lines = [json.loads(x) for x in truth.read_text().splitlines() if x.strip()]
    steps_json = [x for x in lines if x["type"] == "step"]
    assert len(steps_json) == sc.horizon_steps

    rrd = tmp_path / "truth.rrd"
    rec = start(RecordingOptions(save_path=rrd))
    with rec:
        totals = record_truth_jsonl(rec, truth)
    verify_recording(rrd)
    data = read_recording(rrd)
    assert data.n_blueprints == 1
    quiet = tmp_path / "quiet.rrd"  # --no-blueprint: a part whose layout another process sends
    with start(RecordingOptions(save_path=quiet, blueprint=False)) as rec:
        record_truth_jsonl(rec, truth)
    assert read_recording(quiet).n_blueprints == 0
    assert {"/map/agents/uav_0", "/map/targets/tgt_1", "/map/area", "/score/F_total"} <= data.entity_paths
    steps, f_step = data.series("/score/F_step", SCALAR)
    assert steps.tolist() == [global_step(0, x["step"], sc.horizon_steps) for x in steps_json]
    assert f_step.tolist() == [x["F_k"] for x in steps_json]
    _, f_total = data.series("/score/F_total", SCALAR)
    assert f_total.tolist() == [x["F"] for x in steps_json]
    np.testing.assert_allclose(data.sim_times("/score/F_total", SCALAR), [x["sim_time_s"] for x in steps_json],
                               atol=1e-6)
    assert totals == {0: steps_json[-1]["F"]}


_PART = textwrap.dedent("""
    import sys
    from pathlib import Path
    import numpy as np
    from mav_sat.learning.scenario import Scenario
    from mav_sat.viz import RecordingOptions, start
    role, rid, out = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    sc = Scenario(n_agents=2)
    rec = start(RecordingOptions(save_path=out, recording_id=rid, headless=True))
    if role == "sitl":
        rec.log_scene(sc)
        for k in range(1, 4):
            rec.log_world_step(10.0 + k, k, [[25, 25], [26, 25]], [[k, 40], [50 - k, 5]], np.zeros((2, 2), bool), 0, 0,
                               episode=0)
    else:
        tracks = {0: [(3, [10, 40], np.diag([1.0, 4.0]))], 1: [(3, [11, 40], np.eye(2))], 2: []}
        for k in range(3):
            rec.log_decision(0, 10.0 + k, k, [25, 25], "+x1", np.arange(9.0), [26, 25], tracks=tracks[k],
                             action_index=1, k=k + 1)
        rec.log_event("failsafe", "heartbeat lost: hold", agent_id=0)
    if role == "killed":  # a controller SIGKILLed mid-flight: its part never gets a footer
        import os, signal
        rec.stream.flush()
        os.kill(os.getpid(), signal.SIGKILL)
    rec.close()
""")


@pytest.mark.slow
def test_separate_processes_share_one_recording(tmp_path):
    """sitl and a controller, each in its own process with the same recording id, save their
    own part; the merged file is ONE recording that passes rerun rrd verify, even with the
    part of a controller that was killed."""
    parts = []
    for role in ("sitl", "uav_0", "killed"):
        out = tmp_path / f"{role}.rrd"
        r = subprocess.run([sys.executable, "-c", _PART, role, "one-flight", str(out)], timeout=300, cwd=ROOT)
        assert r.returncode == (-9 if role == "killed" else 0)
        parts.append(out)
    with pytest.raises(RuntimeError, match="verify"):
        verify_recording(parts[-1])  # no footer
    merged = merge_recordings(parts, tmp_path / "flight.rrd")
    verify_recording(merged)
    data = read_recording(merged)
    assert data.recording_id == "one-flight"
    assert {"/map/agents/uav_1", "/score/F_total", "/map/tracks/uav_0/3", "/map/tracks/uav_0/3/cov",
            "/decisions/uav_0/q", "/events/uav_0"} <= data.entity_paths
    assert data.latest_at("/map/tracks/uav_0/3", "Points2D:positions", 1) == [[11.0, 40.0]]
    assert data.latest_at("/map/tracks/uav_0/3", "Points2D:positions", 2) is None  # cleared when it went


def test_nothing_is_recorded_unless_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert start(None) is None
    assert start(RecordingOptions()) is None
    assert start(RecordingOptions(headless=True, recording_id="x")) is None
    p = argparse.ArgumentParser()
    add_recording_args(p)
    assert start(options_from_args(p.parse_args([]))) is None
    assert start(options_from_args(p.parse_args(["--headless"]))) is None
    assert list(tmp_path.iterdir()) == []
    # Importing the hooks costs nothing on a companion computer: rerun stays unimported.
    code = ("import sys, mav_sat.viz, mav_sat.onboard.controller; assert 'rerun' not in sys.modules, 'rerun imported'; "
            "assert 'mav_sat.learning.training' not in sys.modules and 'mav_sat.viz.simulated' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300, cwd=ROOT)


def test_recording_flags():
    p = argparse.ArgumentParser()
    add_recording_args(p)
    o = options_from_args(p.parse_args(["--save", "a.rrd", "--recording-id", "rid"]))
    assert (o.save_path, o.connect_url, o.recording_id, o.wanted) == (Path("a.rrd"), None, "rid", True)
    o = options_from_args(p.parse_args(["--rerun-connect"]))
    assert o.connect_url == "rerun+http://127.0.0.1:9876/proxy" and o.spawn_viewer
    o = options_from_args(p.parse_args(["--rerun-connect", "--headless"]))
    assert o.connect_url == "rerun+http://127.0.0.1:9876/proxy" and not o.spawn_viewer
    assert options_from_args(p.parse_args(["--rerun-connect", "9000"])).connect_url == "rerun+http://127.0.0.1:9000/proxy"
    assert options_from_args(p.parse_args(["--rerun-connect", "10.0.0.2:9000"])).connect_url == \
        "rerun+http://10.0.0.2:9000/proxy"
    with pytest.raises(ValueError, match="--rerun-connect"):
        options_from_args(p.parse_args(["--rerun-connect", "nonsense"]))
    part = RecordingOptions(save_path=Path("runs/f.rrd"), recording_id="r").for_part("uav_2")
    assert (part.save_path, part.recording_id, part.headless) == (Path("runs/f.rrd.parts/uav_2.rrd"), "r", True)
    assert options_from_args(p.parse_args(part.cli_args())) == part  # what a parent hands a child process
    quiet = options_from_args(p.parse_args(["--save", "s.rrd", "--no-blueprint"]))
    assert not quiet.blueprint and options_from_args(p.parse_args(quiet.cli_args())) == quiet


def test_decision_hook_records_every_decision(tmp_path):
    """A whole decision hook (arrow, Q bars, action, 2 tracks with ellipses, a text line), 201
    times: every decision is in the recording at its step. Its cost is measured by
    tools/bench_decision_hook.py, not asserted here (a timed test fails on a busy host)."""
    rec = start(RecordingOptions(save_path=tmp_path / "hooks.rrd"))
    q = np.linspace(-1, 1, 9)
    tracks = [(1, [10.0, 20.0], np.diag([0.5, 0.2])), (2, [30.0, 5.0], np.eye(2))]
    with rec:
        for k in range(201):
            rec.log_decision(0, float(k), k, [25, 25], "+x1", q, [26, 25], tracks=tracks, action_index=k % 9)
    verify_recording(tmp_path / "hooks.rrd")
    data = read_recording(tmp_path / "hooks.rrd")
    steps, action = data.series("/decisions/uav_0/action", SCALAR)
    assert steps.tolist() == list(range(201)) and action.tolist() == [k % 9 for k in range(201)]
    assert {"/map/tracks/uav_0/1/cov", "/map/tracks/uav_0/2/cov", "/decisions/uav_0/q"} <= data.entity_paths


def test_warm_up_leaves_nothing_in_the_recording(tmp_path):
    """The controller warms its recorder up before the flight (the first use of each archetype is
    slow); the warm-up's decisions and events go to a throwaway stream, never to the flight's."""
    rec = start(RecordingOptions(save_path=tmp_path / "warm.rrd"))
    with rec:
        rec.warm_up()
        rec.log_decision(1, 5.0, 7, [25, 25], "+x1", np.zeros(9), [26, 25], action_index=3)
    verify_recording(tmp_path / "warm.rrd")
    data = read_recording(tmp_path / "warm.rrd")
    assert not any("uav_0" in p for p in data.entity_paths), sorted(data.entity_paths)
    assert not any("events" in p for p in data.entity_paths), sorted(data.entity_paths)
    steps, action = data.series("/decisions/uav_1/action", SCALAR)
    assert steps.tolist() == [7] and action.tolist() == [3]


def test_covariance_ellipse_is_the_95_percent_contour():
    cov = np.array([[4.0, 1.5], [1.5, 1.0]])
    pts = covariance_ellipse_xy([3.0, -2.0], cov)
    d = pts - [3.0, -2.0]
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d), CHI2_2DOF_95, rtol=1e-9)
    assert np.all(np.isfinite(covariance_ellipse_xy([0, 0], np.full((2, 2), np.nan))))


def test_evaluate_records_simulator_and_p1(tmp_path, capsys):
    from mav_sat.cli import main

    ep_file = tmp_path / "fig3.json"
    save_episodes_file(ep_file, fig3_episode())
    out = tmp_path / "eval.rrd"
    assert main(["evaluate", "--policy", str(POLICY), "--episodes-file", str(ep_file), "--save", str(out),
                 "--record-p1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["recording"]["labels"] == ["sim", "p1"] and result["recording"]["episodes"] == 1
    verify_recording(out)
    data = read_recording(out)
    assert data.series("/sim/score/F_total", SCALAR)[1][-1] == result["per_episode_f"][0]
    assert data.series("/p1/score/F_total", SCALAR)[1][-1] >= result["per_episode_f"][0]
    # and without a recording flag nothing is written
    assert main(["evaluate", "--policy", str(POLICY), "--episodes-file", str(ep_file), "--json"]) == 0
    assert "recording" not in json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eval.rrd", "fig3.json"]
