"""The ``paper+step`` feature set (issue 15): a 19th state number, the step index of the state.

The paper's files keep their exact metadata and decisions; a policy with the step feature names
its feature set, and the learning side (compiled greedy flight), the policy's inference rule and
the onboard DecisionMaker decide the same from the same observations and step."""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest

from mav_sat.learning import qlearning as ql
from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.features import FEATURE_SETS, N_FEATURES, known_targets, team_features
from mav_sat.learning.kernel_args import scene_args
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoder, TileCoderConfig, tile_rows
from mav_sat.onboard.controller.decision import DecisionMaker
from mav_sat.onboard.geofence import Geofence
from mav_sat.policy import Policy, PolicyError, _checksum, load_policy, save_policy

ROOT = Path(__file__).resolve().parent.parent


def _random_policy(sc: Scenario, step_width: float, seed: int = 0) -> Policy:
    coder = TileCoderConfig(step_width=step_width)
    w = np.random.default_rng(seed).normal(0.0, 1.0, (sc.n_agents, coder.n_rows, sc.n_actions)).astype(np.float32)
    return Policy(scenario=sc, coder_config=coder, weights=w, reward="D")


def test_the_papers_coder_and_files_are_unchanged():
    assert "step_width" not in TileCoderConfig().to_dict() and TileCoderConfig().n_features == N_FEATURES == 18
    assert FEATURE_SETS == {"paper": 18, "paper+step": 19}
    for name in ("n4_d", "n2_g"):
        pol = load_policy(ROOT / "policies" / f"{name}.npz")
        assert not pol.uses_step and pol.n_features == 18
        assert pol.metadata()["features"] == {"n_features": 18, "empty_distance_m": pol.empty_distance_m}
    with pytest.raises(ValueError, match="step_width"):
        TileCoderConfig(step_width=-1.0)


def test_the_step_moves_the_tiles_only_with_a_step_width():
    coder = TileCoder.build(TileCoderConfig(step_width=10.0))
    s = team_features(np.array([[25.0, 25.0], [28.0, 22.0]]), np.array([[30.0, 30.0]]), np.array([True]))[0]
    rows = [tile_rows(coder, np.append(s, t)) for t in (0, 1, 15, 29)]
    assert not np.array_equal(rows[0], rows[2]) and not np.array_equal(rows[2], rows[3])
    # neighbouring steps share most tiles (generalisation along the step), far ones few
    assert np.sum(rows[0] == rows[1]) > np.sum(rows[0] == rows[3])


def test_a_step_policy_names_its_feature_set_and_bad_files_are_refused(tmp_path):
    sc = Scenario(n_agents=2, n_targets=4, target_entry="all_sides")
    pol = _random_policy(sc, 10.0)
    path = tmp_path / "step.npz"
    save_policy(pol, path)
    back = load_policy(path)
    assert back.uses_step and back.n_features == 19 and back.coder_config.step_width == 10.0
    assert back.metadata()["features"] == {"n_features": 19, "empty_distance_m": 0.0, "set": "paper+step"}
    np.testing.assert_array_equal(back.weights, pol.weights)

    def rewrite(change) -> Path:  # a consistent checksum over changed metadata: only the check can refuse it
        meta = pol.metadata()
        change(meta)
        meta["checksum"] = _checksum(pol.weights, meta)
        out = tmp_path / "bad.npz"
        np.savez(out, weights=pol.weights,
                 meta=np.frombuffer(json.dumps(meta, sort_keys=True).encode(), dtype=np.uint8))
        assert zipfile.is_zipfile(out)
        return out

    with pytest.raises(PolicyError, match="18 features, expected 19"):
        load_policy(rewrite(lambda m: m["features"].update(n_features=18, set="paper")))
    with pytest.raises(PolicyError, match="feature set 'paper\\+time' is not one this code knows"):
        load_policy(rewrite(lambda m: m["features"].update(set="paper+time")))
    with pytest.raises(PolicyError, match="19 features, expected 18"):
        load_policy(rewrite(lambda m: m["tile_coder"].pop("step_width")))


def test_learning_side_inference_rule_and_onboard_decision_agree_on_the_step():
    sc = Scenario(n_agents=3, n_targets=4, target_entry="all_sides")
    pol = _random_policy(sc, 10.0, seed=3)
    eps = sample_episodes(sc, 6, 21)
    traj = eps.trajectories(sc)
    e, horizon = traj.shape[0], sc.horizon_steps
    f = np.empty(e)
    pos = np.empty((e, horizon + 1, 3, 2))
    act = np.empty((e, horizon, 3), np.int64)
    det = np.empty((e, horizon + 1, 3, 4), np.bool_)
    ql.greedy_episodes(pol.weights, traj, *scene_args(sc, pol.coder, pol.empty_distance_m), f, pos, act, det)
    fence = Geofence.from_scenario(sc, 2.0, 30.0)
    makers = [DecisionMaker(pol, j, fence, 10.0) for j in range(3)]
    changed_by_step = 0
    for ep in range(e):
        for t in range(1, horizon + 1):
            agents, tg = pos[ep, t - 1], traj[ep, t - 1]
            known = known_targets(det[ep, t - 1], sc.share_detections)[0]
            for j in range(3):
                a = pol.act(j, agents, tg, known, step=t - 1)  # decision t sees the state of step t - 1
                assert a == act[ep, t - 1, j]
                kt = tg[known]
                gaps = np.hypot(*(kt[:, None, :] - kt[None, :, :]).transpose(2, 0, 1))[np.triu_indices(len(kt), 1)]
                if np.all(gaps > 2.5):  # no two targets the decision path merges (merge_radius_m 2)
                    d = makers[j].decide(agents[j], np.delete(agents, j, axis=0), kt, step=t - 1)
                    assert d.action == a and d.features[N_FEATURES] == t - 1
                changed_by_step += a != pol.act(j, agents, tg, known, step=(t + 14) % horizon)
    assert changed_by_step > 0, "the step never changed a decision: the check would prove little"
    assert all(m.errors == 0 for m in makers)


def test_a_step_policy_without_its_step_stays_and_counts_an_error():
    sc = Scenario(n_agents=2)
    pol = _random_policy(sc, 10.0)
    dm = DecisionMaker(pol, 0, Geofence.from_scenario(sc, 2.0, 30.0), 10.0)
    d = dm.decide((20.0, 20.0), [(30.0, 30.0)], [])
    assert d.action == 0 and dm.errors == 1
    with pytest.raises(ValueError, match="step index"):
        pol.act(0, np.array([[20.0, 20.0], [30.0, 30.0]]), np.zeros((0, 2)), np.zeros(0, bool))


#: A fake vehicle that arrives within a step (see mav_sat.sitl.config: the defaults are PX4's controller).
STIFF_VEHICLE = ("--position-gain-1-s", "20", "--max-accel-m-s2", "100", "--max-jerk-m-s3", "100000",
                 "--velocity-time-constant-s", "0.02", "--max-speed-m-s", "30")


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.timeout(600)
def test_a_step_policy_flies_the_simulators_path_through_the_controller(tmp_path):
    """The controller's decision k uses the state of step k - 1 (protocol -> DecisionMaker): one
    vehicle of a step policy flies, on the fake, the simulator's path until the first detection
    (its state is then its own cell and the step only). The fake's vehicles are made stiff here so
    that they arrive on each cell within the step (by default they lag one decision, as real
    firmware does, which would hide the step offset this test is about)."""
    from mav_sat.experiments.harness.mission import MissionConfig, run_mission
    from mav_sat.sitl.testing import port_block

    sc = Scenario(n_agents=1)
    traj = sample_episodes(sc, 1, 3).trajectories(sc)
    pol = None
    for seed in range(50):  # a policy that moves, and whose moves the step changes, before a detection
        cand = _random_policy(sc, 10.0, seed=seed)
        f = np.empty(1)
        pos = np.empty((1, sc.horizon_steps + 1, 1, 2))
        act = np.empty((1, sc.horizon_steps, 1), np.int64)
        det = np.empty((1, sc.horizon_steps + 1, 1, sc.n_targets), np.bool_)
        ql.greedy_episodes(cand.weights, traj, *scene_args(sc, cand.coder, 0.0), f, pos, act, det)
        seen = det[0, :, 0].any(axis=1)
        first_det = int(np.argmax(seen)) if seen.any() else sc.horizon_steps + 1
        none = np.zeros(sc.n_targets, bool)
        step_matters = any(cand.act(0, pos[0, t, :], traj[0, t], none, step=0) != act[0, t, 0]
                           for t in range(1, first_det - 1))
        if first_det >= 8 and np.abs(np.diff(pos[0, :first_det, 0], axis=0)).sum() >= 10 and step_matters:
            pol, sim_pos = cand, pos[0, :, 0]
            break
    assert pol is not None, "no random policy moved enough before its first detection"
    path = tmp_path / "step1.npz"
    save_policy(pol, path)
    ep_file = tmp_path / "episodes.json"
    from mav_sat.learning.episodes import save_episodes_file

    save_episodes_file(ep_file, sample_episodes(sc, 1, 3))
    res = run_mission(MissionConfig(vehicles=1, policy=str(path), episodes=None, seed=None,
                                    episodes_file=str(ep_file), speedup=5.0, port_base=port_block().offboard_base,
                                    workdir=str(tmp_path / "m"), extra_sitl_args=STIFF_VEHICLE))
    assert res["episodes_flown"] == 1
    steps = [json.loads(ln) for ln in (tmp_path / "m" / "truth.jsonl").read_text().splitlines()
             if ln.startswith('{"type":"step"')]
    flown = {s["step"]: s["vehicles_xy"][0] for s in steps if s["episode"] == 0}
    compared = [k for k in range(1, first_det) if k in flown]
    assert len(compared) >= 7
    for k in compared:
        assert np.hypot(*(np.array(flown[k]) - sim_pos[k])) < 0.5, f"step {k}: flew {flown[k]}, simulator {sim_pos[k]}"
