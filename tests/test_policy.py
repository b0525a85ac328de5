"""Policy files: round trip, inference equals training's greedy path, every bad-file case."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.features import known_targets, team_features
from mav_sat.learning.rewards import detection_matrix
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoderConfig
from mav_sat.learning.training import greedy_scores
from mav_sat.policy import FORMAT_VERSION, Policy, PolicyError, load_policy, save_policy


def make_policy(n=2, bits=5, seed=0) -> Policy:
    sc = Scenario(n_agents=n)
    cfg = TileCoderConfig(bits=bits)
    w = np.random.default_rng(seed).normal(0, 0.05, (n, cfg.n_rows, sc.n_actions)).astype(np.float32)
    return Policy(scenario=sc, coder_config=cfg, weights=w, reward="D", seed=seed,
                  train_config={"episodes": 1}, evaluation={"mean_f": 1.0})


@pytest.fixture
def saved(tmp_path):
    p = tmp_path / "pol.npz"
    pol = make_policy()
    save_policy(pol, p)
    return pol, p


def test_round_trip_is_exact(saved):
    pol, p = saved
    back = load_policy(p, expect_scenario=pol.scenario, expect_actions=pol.scenario.action_names)
    np.testing.assert_array_equal(back.weights, pol.weights)
    assert back.scenario == pol.scenario and back.coder_config == pol.coder_config
    assert back.metadata() == pol.metadata()


def test_npz_has_no_pickles(saved):
    _, p = saved
    with np.load(p, allow_pickle=False) as z:
        assert set(z.files) == {"weights", "meta"}
        assert z["meta"].dtype == np.uint8


def test_inference_path_gives_the_training_path_actions():
    pol = make_policy(n=3, bits=6, seed=4)
    sc = pol.scenario
    eps = sample_episodes(sc, 20, 11)
    traj = eps.trajectories(sc)
    f, pos, act, _ = greedy_scores(sc, pol.coder, pol.weights, traj, pol.empty_distance_m, record=True)
    for e in range(len(eps)):
        agents = pos[e, 0].copy()
        det = detection_matrix(agents, traj[e, 0], sc.detection_radius_m)
        for t in range(1, sc.horizon_steps + 1):
            feats = team_features(agents, traj[e, t - 1], known_targets(det, True), pol.empty_distance_m)
            acts = [pol.greedy_action(j, feats[j]) for j in range(sc.n_agents)]
            assert acts == act[e, t - 1].tolist()
            agents = agents + sc.action_deltas_m[acts]
            det = detection_matrix(agents, traj[e, t], sc.detection_radius_m)


def rewrite(p, weights=None, meta_change=None, keep_checksum=True):
    with np.load(p, allow_pickle=False) as z:
        w = z["weights"] if weights is None else weights
        meta = json.loads(bytes(z["meta"]).decode())
    if meta_change:
        meta_change(meta)
    np.savez(p, weights=w, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8))


def test_missing_file(tmp_path):
    with pytest.raises(PolicyError, match="does not exist"):
        load_policy(tmp_path / "none.npz")


def test_truncated_file(saved):
    _, p = saved
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(PolicyError, match="truncated or corrupted"):
        load_policy(p)


def test_garbage_file(tmp_path):
    p = tmp_path / "junk.npz"
    p.write_bytes(b"\x00" * 100)
    with pytest.raises(PolicyError, match="not a readable .npz"):
        load_policy(p)


def test_flipped_weight_is_caught_by_checksum(saved):
    pol, p = saved
    w = pol.weights.copy()
    w[0, 3, 1] += 1.0
    rewrite(p, weights=w)
    with pytest.raises(PolicyError, match="checksum mismatch"):
        load_policy(p)


def test_edited_metadata_is_caught_by_checksum(saved):
    _, p = saved
    rewrite(p, meta_change=lambda m: m.update(reward="G"))
    with pytest.raises(PolicyError, match="checksum mismatch"):
        load_policy(p)


def test_future_version(saved):
    _, p = saved
    rewrite(p, meta_change=lambda m: m.update(format_version=FORMAT_VERSION + 1))
    with pytest.raises(PolicyError, match="newer than this mav_sat reads"):
        load_policy(p)


def test_other_scenario_is_refused(saved):
    _, p = saved
    with pytest.raises(PolicyError, match="another scenario.*n_agents: 2 != 4"):
        load_policy(p, expect_scenario=Scenario(n_agents=4))


def test_other_action_set_is_refused(saved):
    _, p = saved
    with pytest.raises(PolicyError, match="actions"):
        load_policy(p, expect_actions=("stay", "+x1"))


def test_missing_array(tmp_path):
    p = tmp_path / "w.npz"
    np.savez(p, weights=np.zeros(3, np.float32))
    with pytest.raises(PolicyError, match="missing array"):
        load_policy(p)


def test_pickled_object_array_is_refused(tmp_path):
    p = tmp_path / "pickle.npz"
    np.savez(p, weights=np.array([{"evil": 1}], dtype=object), meta=np.zeros(2, np.uint8))
    with pytest.raises(PolicyError):
        load_policy(p)


def test_non_json_metadata(tmp_path):
    p = tmp_path / "m.npz"
    np.savez(p, weights=np.zeros(3, np.float32), meta=np.frombuffer(b"\xff\xfe{", np.uint8))
    with pytest.raises(PolicyError, match="not valid JSON"):
        load_policy(p)


def test_zip_member_corruption(saved, tmp_path):
    _, p = saved
    raw = bytearray(p.read_bytes())
    with zipfile.ZipFile(p) as zf:
        info = zf.getinfo("weights.npy")
    pos = info.header_offset + 30 + len(info.filename) + 200
    raw[pos] ^= 0xFF
    p.write_bytes(bytes(raw))
    with pytest.raises(PolicyError):
        load_policy(p)


def test_save_is_atomic_and_leaves_no_temp(tmp_path):
    p = tmp_path / "sub" / "pol.npz"
    save_policy(make_policy(), p)
    save_policy(make_policy(seed=1), p)
    assert sorted(x.name for x in p.parent.iterdir()) == ["pol.npz"]


def test_wrong_weight_shape():
    sc = Scenario(n_agents=2)
    with pytest.raises(PolicyError, match="float32 of shape"):
        Policy(scenario=sc, coder_config=TileCoderConfig(bits=5), weights=np.zeros((2, 3, 9), np.float32),
               reward="D")
