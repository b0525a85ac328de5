"""Tracker: closed-form KF steps, gating and GNN, then simulated tracks on the paper's lines.

Simulated figures come from ``mav_sat.experiments.studies.tracker_eval.simulate``: 20 seeded runs per
case, sensor model with range sigma 0.5 m, 5 deg sectors, 10 % dropouts, 0.2 false
returns per scan, R0 = 5 m.
Measured on three disjoint seed batches (the tests run the first; ``python
tools/bench_decision.py --figures`` prints them again):

    case        RMSE (raw)           OSPA all    OSPA steady  switches/20 runs
    crossing    0.34-0.46 (0.47-0.53) 1.89-2.15  1.13-1.37    0-3
    following   0.32-0.35 (0.47-0.49) 0.52-0.54  0.29-0.30    3-4
    two at POI  0.39-0.44 (0.51-0.52) 1.53-1.63  0.50-0.58    1-4

RMSE is over steps where a visible target has a confirmed track within 3 m; "raw" is the
converted return nearest the target, i.e. no filter. OSPA (c = 5 m, p = 2) compares the
confirmed tracks within R0 with the targets within R0 at every step where either exists;
it is dominated by cardinality: M-of-N needs 3 hits, so a target entering view costs about
two steps at c = 5 m, and a target on the R0 edge may be inside while its estimate is
outside. A fixed sensor sees each pass for only ~9 scans, so those terms weigh most there;
"steady" leaves out steps within N = 4 scans of a target entering view. Thresholds sit
15-25 % above the worst batch, so seed noise passes and a real regression does not.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mav_sat.experiments.studies.tracker_eval import SimResult, simulate, summary
from mav_sat.learning.scenario import Scenario
from mav_sat.onboard.ranging import returns_to_points
from mav_sat.onboard.tracker import Tracker, TrackerConfig, gnn_associate
from mav_sat.onboard.tracker.metrics import gospa, ospa, position_rmse
from mav_sat.onboard.tracker.models import H
from mav_sat.sitl.sensor_model import RangingSensorModel


# -- closed form ----------------------------------------------------------------------------
def one_track(cfg: TrackerConfig, z: np.ndarray, R: np.ndarray) -> Tracker:
    tr = Tracker(cfg)
    tr.update_points(0.0, [z], [R], confirmed=True)
    return tr


def test_predict_is_F_P_Ft_plus_Q() -> None:
    cfg = TrackerConfig(accel_psd_m2_s3=0.3, init_speed_std_m_s=0.8, peer_covariance_scale=1.0)
    z, R = np.array([10.0, 20.0]), np.array([[0.4, 0.1], [0.1, 0.3]])
    tr = one_track(cfg, z, R)
    (t0,) = tr.tracks
    x0, P0 = t0.x.copy(), t0.P.copy()
    np.testing.assert_array_equal(x0, [10.0, 0.0, 20.0, 0.0])
    np.testing.assert_array_equal(P0[np.ix_([0, 2], [0, 2])], R)
    dt, q = 0.7, 0.3
    F = np.array([[1, dt, 0, 0], [0, 1, 0, 0], [0, 0, 1, dt], [0, 0, 0, 1]], float)
    blk = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    Q = np.zeros((4, 4))
    Q[:2, :2] = blk
    Q[2:, 2:] = blk
    (t1,) = tr.predict(dt)
    np.testing.assert_allclose(t1.x, F @ x0, atol=1e-12)
    np.testing.assert_allclose(t1.P, F @ P0 @ F.T + Q, atol=1e-12)
    # two half steps equal one step (exact discretisation)
    tr2 = one_track(cfg, z, R)
    tr2.predict(dt / 2)
    (t2,) = tr2.predict(dt)
    np.testing.assert_allclose(t2.P, t1.P, atol=1e-12)


def test_update_is_textbook_kf() -> None:
    cfg = TrackerConfig(peer_covariance_scale=1.0)
    tr = one_track(cfg, np.array([10.0, 20.0]), np.diag([0.25, 0.25]))
    (prior,) = tr.predict(1.0)
    x, P = prior.x, prior.P
    z, R = np.array([10.4, 19.7]), np.array([[0.2, 0.05], [0.05, 0.3]])
    assert tr.update_points(1.0, [z], [R]) == [0]
    (post,) = tr.tracks
    S = H @ P @ H.T + R
    K = P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(post.x, x + K @ (z - H @ x), atol=1e-12)
    np.testing.assert_allclose(post.P, (np.eye(4) - K @ H) @ P, atol=1e-12)


def test_own_return_update_uses_converted_measurement() -> None:
    cfg = TrackerConfig(peer_covariance_scale=1.0)
    own = np.array([8.0, 18.0])
    tr = one_track(cfg, np.array([10.0, 20.0]), np.diag([0.25, 0.25]))
    (prior,) = tr.predict(1.0)
    ret = np.array([[2.9, math.radians(45.0)]])
    (post,) = tr.step(1.0, own, ret)
    z, R = returns_to_points(own, ret, cfg.sigma_range_m, cfg.sigma_bearing_rad)
    S = H @ prior.P @ H.T + R[0]
    K = prior.P @ H.T @ np.linalg.inv(S)
    np.testing.assert_allclose(post.x, prior.x + K @ (z[0] - H @ prior.x), atol=1e-12)
    assert post.detected and post.hits == 1
    assert not tr.predict(2.0)[0].detected  # time moved on without a return


def test_gate_rejects_far_return_and_births_a_new_track() -> None:
    tr = one_track(TrackerConfig(), np.array([10.0, 20.0]), np.diag([0.25, 0.25]))
    tracks = tr.step(1.0, (10.0, 20.0), [[4.0, math.pi]])  # 4 m south of the track
    assert [t.id for t in tracks] == [0, 1]
    assert not tracks[0].detected and tracks[1].detected and not tracks[1].confirmed


def test_gnn_is_global_not_greedy() -> None:
    # Greedy nearest neighbour gives track 0 measurement 0 (d2 = 0.81), leaving track 1
    # measurement 1 outside its gate; GNN assigns both.
    z_pred = np.array([[0.0, 0.0], [2.0, 0.0]])
    S_pred = np.stack([np.eye(2) * 0.5] * 2)
    z = np.array([[0.9, 0.0], [-1.2, 0.0]])
    R = np.stack([np.eye(2) * 0.5] * 2)
    a = gnn_associate(z_pred, S_pred, z, R, gate_d2=3.0)
    assert sorted(map(tuple, a.pairs.tolist())) == [(0, 1), (1, 0)]
    assert a.unassigned_tracks.size == 0 and a.unassigned_measurements.size == 0


def _brute_force_gnn(in_gate: np.ndarray, cost: np.ndarray) -> set[tuple[int, int]]:
    """Every one-to-one matching of gated pairs: the most pairs, then the least cost."""
    n_t, n_m = in_gate.shape
    best: tuple[int, float, set[tuple[int, int]]] = (0, 0.0, set())

    def rec(i: int, used: frozenset[int], pairs: list[tuple[int, int]], c: float) -> None:
        nonlocal best
        if i == n_t:
            if (len(pairs), -c) > (best[0], -best[1]):
                best = (len(pairs), c, set(pairs))
            return
        rec(i + 1, used, pairs, c)
        for j in range(n_m):
            if in_gate[i, j] and j not in used:
                rec(i + 1, used | {j}, [*pairs, (i, j)], c + cost[i, j])

    rec(0, frozenset(), [], 0.0)
    return best[2]


def test_gnn_matches_brute_force_on_random_instances() -> None:
    from mav_sat.onboard.tracker.associator import mahalanobis_d2

    rng = np.random.default_rng(5)
    for _ in range(300):
        n_t, n_m = int(rng.integers(1, 5)), int(rng.integers(1, 5))
        z_pred = rng.uniform(0, 4, (n_t, 2))
        S_pred = np.stack([np.eye(2) * rng.uniform(0.1, 1.0) for _ in range(n_t)])
        z = rng.uniform(0, 4, (n_m, 2))
        R = np.stack([np.eye(2) * rng.uniform(0.1, 0.5) for _ in range(n_m)])
        a = gnn_associate(z_pred, S_pred, z, R, gate_d2=6.0)
        d2, logdet = mahalanobis_d2(z_pred, S_pred, z, R)
        expect = _brute_force_gnn(d2 <= 6.0, d2 + logdet)
        assert set(map(tuple, a.pairs.tolist())) == expect
        # per group: the same thing on each group's columns
        groups = rng.integers(0, 2, n_m)
        g = gnn_associate(z_pred, S_pred, z, R, gate_d2=6.0, groups=groups)
        expect_g = set()
        for label in np.unique(groups):
            cols = np.flatnonzero(groups == label)
            sub = _brute_force_gnn((d2 <= 6.0)[:, cols], (d2 + logdet)[:, cols])
            expect_g |= {(i, int(cols[j])) for i, j in sub}
        assert set(map(tuple, g.pairs.tolist())) == expect_g


def test_confirmation_is_m_of_n() -> None:
    cfg = TrackerConfig(confirm_m=3, confirm_n=4)
    tr = Tracker(cfg)
    own, ret = (0.0, 0.0), [[3.0, 0.0]]
    assert not tr.step(0.0, own, ret)[0].confirmed  # hit 1 (birth)
    assert not tr.step(1.0, own, [])[0].confirmed  # miss
    assert not tr.step(2.0, own, ret)[0].confirmed  # hit 2
    (t,) = tr.step(3.0, own, ret)  # hit 3 of the last 4
    assert t.confirmed and t.id == 0
    # a tentative track with two misses in its window is dropped
    tr = Tracker(cfg)
    tr.step(0.0, own, ret)
    tr.step(1.0, own, [])
    assert tr.step(2.0, own, []) == []


def test_confirmed_track_deleted_after_k_misses_only_when_visible() -> None:
    cfg = TrackerConfig(max_misses=3)
    tr = Tracker(cfg)
    for k in range(4):
        tr.step(float(k), (0.0, 0.0), [[3.0, 0.0]])
    assert tr.confirmed_tracks
    # sensor far away: the track is not expected visible, so no misses are counted
    for k in range(4, 8):
        (t,) = tr.step(float(k), (40.0, 40.0), [])
        assert t.consecutive_misses == 0
    tr2 = Tracker(cfg)
    for k in range(4):
        tr2.step(float(k), (0.0, 0.0), [[3.0, 0.0]])
    assert len(tr2.step(4.0, (0.0, 0.0), [])) == 1
    assert len(tr2.step(5.0, (0.0, 0.0), [])) == 1
    assert tr2.step(6.0, (0.0, 0.0), []) == []  # third consecutive miss
    assert tr2.n_deaths == 1


def test_no_miss_where_the_sensor_did_not_look() -> None:
    from mav_sat.onboard.ranging import UINT16_MAX, decode_obstacle_distance

    def scan(sector_cm: dict[int, int], default: int) -> object:
        d = [default] * 72
        for i, v in sector_cm.items():
            d[i] = v
        return decode_obstacle_distance(distances=d, increment=5, min_distance=10, max_distance=500, frame=1)

    tr = Tracker(TrackerConfig(max_misses=3))
    for k in range(4):  # a target 3 m north
        tr.step(float(k), (0.0, 0.0), scan({0: 300}, 501))
    assert tr.confirmed_tracks
    # the north sectors report "unknown" (a partial field of view): no misses
    for k in (4.0, 4.5, 5.0, 5.5):
        (t,) = tr.step(k, (0.0, 0.0), scan({}, UINT16_MAX))
        assert t.consecutive_misses == 0
    # a rejected message is no scan at all
    bad = decode_obstacle_distance(distances=[300] * 72, increment=0, min_distance=10, max_distance=500)
    (t,) = tr.step(6.0, (0.0, 0.0), bad)
    assert t.consecutive_misses == 0 and tr.n_rejected_scans == 1
    # looked there and saw nothing: misses, deleted after 3
    assert len(tr.step(6.2, (0.0, 0.0), scan({}, 501))) == 1
    assert len(tr.step(6.4, (0.0, 0.0), scan({}, 501))) == 1
    assert tr.step(6.6, (0.0, 0.0), scan({}, 501)) == []


def test_coasting_track_deleted_when_covariance_too_large() -> None:
    tr = one_track(TrackerConfig(max_position_std_m=3.0, max_coast_s=100.0), np.zeros(2), np.eye(2) * 0.25)
    alive = [bool(tr.predict(float(k))) for k in range(1, 40)]
    died = alive.index(False) + 1
    assert 3 <= died <= 30


def test_peer_points_fuse_with_own_track_and_start_confirmed() -> None:
    tr = Tracker()
    assert tr.update_points(0.0, [[30.0, 30.0]], np.eye(2) * 0.3) == [0]
    (t,) = tr.tracks
    assert t.confirmed and t.source == "peer"
    for k in range(1, 4):
        tracks = tr.step(float(k), (27.0, 30.0), [[3.0, math.pi / 2]])
        assert [x.id for x in tracks] == [0]  # own returns update the peer's track
    assert tr.update_points(4.0, [[30.1, 29.9]], np.eye(2) * 0.3) == [0]
    assert tr.update_points(4.0, [[10.0, 10.0]], np.eye(2) * 0.3, initiate=False) == [-1]
    assert [x.id for x in tr.tracks] == [0]
    # a second point in the same call inside track 0's gate neither updates nor births
    assert tr.update_points(5.0, [[30.1, 30.0], [30.2, 29.8]], np.eye(2) * 0.3) in ([0, -1], [-1, 0])
    assert [x.id for x in tr.tracks] == [0]


def test_fused_update_equals_sequential_updates() -> None:
    cfg = TrackerConfig(peer_covariance_scale=1.0)
    pts = np.array([[10.3, 19.8], [9.8, 20.1], [10.1, 20.4]])
    covs = np.array([[[0.2, 0.05], [0.05, 0.3]], np.eye(2) * 0.4, [[0.5, -0.1], [-0.1, 0.2]]])
    a = one_track(cfg, np.array([10.0, 20.0]), np.eye(2) * 0.25)
    a.predict(1.0)
    assert a.update_points(1.0, pts, covs, source_ids=[1, 2, 3]) == [0, 0, 0]
    b = one_track(cfg, np.array([10.0, 20.0]), np.eye(2) * 0.25)
    b.predict(1.0)
    for p, c in zip(pts, covs, strict=True):
        b.update_points(1.0, [p], [c])
    np.testing.assert_allclose(a.tracks[0].x, b.tracks[0].x, atol=1e-12)
    np.testing.assert_allclose(a.tracks[0].P, b.tracks[0].P, atol=1e-12)


def test_several_peers_reporting_a_new_target_make_one_track() -> None:
    tr = Tracker()
    pts = [[30.0, 30.0], [10.0, 10.0], [30.2, 29.9], [10.1, 9.8], [30.1, 30.1]]
    ids = tr.update_points(0.0, pts, np.eye(2) * 0.2, source_ids=[7, 7, 8, 8, 9])
    assert ids == [0, 1, 0, 1, 0]
    assert [t.id for t in tr.tracks] == [0, 1]
    # one source's two nearby points are two targets, not one
    tr = Tracker()
    assert tr.update_points(0.0, [[30.0, 30.0], [30.5, 30.0]], np.eye(2) * 0.2) == [0, 1]


def test_boundaries_validate() -> None:
    tr = Tracker()
    tr.step(5.0, (0.0, 0.0), [])
    with pytest.raises(ValueError, match="earlier"):
        tr.step(4.0, (0.0, 0.0), [])
    with pytest.raises(ValueError, match="finite"):
        tr.step(math.nan, (0.0, 0.0), [])
    with pytest.raises(ValueError, match="own_pos_area"):
        tr.step(6.0, (math.nan, 0.0), [])
    with pytest.raises(ValueError, match="own_pos_area"):
        tr.step(6.0, (1.0, 2.0, 3.0), [])
    with pytest.raises(ValueError, match="TrackerConfig"):
        Tracker("fast")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="confirm_m"):
        TrackerConfig(confirm_m=5, confirm_n=4)
    with pytest.raises(ValueError, match="gate_probability"):
        TrackerConfig(gate_probability=1.0)
    with pytest.raises(ValueError, match="source ids"):
        tr.update_points(6.0, [[1.0, 1.0]], np.eye(2), source_ids=[1, 2])
    # garbage returns and peer points are dropped and counted, not raised
    tr.step(6.0, (0.0, 0.0), [[math.nan, 0.0], [-1.0, 0.0], [math.inf, 1.0], [1e300, 0.0]])
    assert tr.n_rejected_returns == 4 and tr.tracks == []
    bad = [[math.inf, 0.0], [0.0, 1.0]]  # infinite off-diagonal passes a determinant check
    assert tr.update_points(6.0, [[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]], [np.eye(2), -np.eye(2), bad]) == [0, -1, -1]
    assert tr.n_rejected_points == 2 and len(tr.tracks) == 1


def test_from_scenario() -> None:
    assert TrackerConfig.from_scenario(Scenario(detection_radius_m=7.0)).sensor_range_m == 7.0


# -- metrics ------------------------------------------------------------------------------------
def test_ospa_gospa_rmse_hand_cases() -> None:
    assert ospa([], [], 5.0) == 0.0
    assert ospa([[0, 0]], [], 5.0) == 5.0
    assert ospa([[0, 0]], [[3, 4]], 10.0) == pytest.approx(5.0)
    # one good match (error 1) and one missed target: ((1 + 25) / 2) ** 0.5
    assert ospa([[0, 0]], [[1, 0], [40, 40]], 5.0) == pytest.approx(math.sqrt(13.0))
    g = gospa([[0, 0], [9, 9]], [[1, 0], [40, 40]], 5.0)
    assert (g.missed, g.false, g.localisation) == (1, 1, pytest.approx(1.0))
    assert g.distance == pytest.approx(math.sqrt(1 + 12.5 * 2))
    assert position_rmse([[0, 0], [0, 0]], [[3, 4], [0, 0]]) == pytest.approx(math.sqrt(12.5))
    with pytest.raises(ValueError, match=r"estimates \(1, 2\) and truths \(2, 2\) must be matched row by row"):
        position_rmse([[0, 0]], [[0, 0], [1, 1]])


# -- simulated tracks -------------------------------------------------------------------------
SENSOR = RangingSensorModel(sigma_range_m=0.5, sector_deg=5.0, dropout_prob=0.1, false_return_rate=0.2)


# Sensor 1 m off the crossing point of the two straight lines (13.1, 33.3): target 1 passes
# at t ~ 19 s, target 2 at t ~ 47 s, and both fly on out of range.
CROSSING = (14.1, 34.3)
N_RUNS = 20


@pytest.fixture(scope="module")
def crossing_runs() -> list[SimResult]:
    return [simulate(s, hover=False, steps=70, sensor_at=CROSSING, sensor=SENSOR) for s in range(N_RUNS)]


@pytest.fixture(scope="module")
def follow_runs() -> list[SimResult]:
    follow = (0, (2.0, 44.0))  # start near target 1's entry and chase it
    return [simulate(100 + s, hover=True, steps=45, follow=follow, sensor=SENSOR) for s in range(N_RUNS)]


@pytest.fixture(scope="module")
def poi_runs() -> list[SimResult]:
    # Fixed sensor 4 m from both POIs: both targets arrive and hover in range together.
    at = (24.5, 23.0)
    return [simulate(200 + s, hover=True, steps=45, sensor_at=at, sensor=SENSOR) for s in range(N_RUNS)]


def test_fixed_sensor_crossing(crossing_runs: list[SimResult]) -> None:
    s = summary(crossing_runs)
    # Raw converted returns have ~0.5 m RMS error; the filter must beat them.
    assert s["rmse_m"] < 0.52 and s["rmse_m"] < 0.95 * s["raw_rmse_m"], s
    assert s["ospa_m"] < 2.5 and s["ospa_steady_m"] < 1.6, s
    assert s["tracked"] >= 0.95 * 2 * N_RUNS, s  # both targets tracked in (almost) every run
    assert s["lag_median"] <= 3 and s["lag_p90"] <= 5, s
    assert s["id_switches"] <= 6 and s["false_confirmed"] <= 6, s


def test_track_deleted_after_target_leaves(crossing_runs: list[SimResult]) -> None:
    delays = [d for r in crossing_runs for d in r.deleted_after_leaving.values()]
    left = sum(1 for r in crossing_runs for i in r.left_at if r.ids_per_target.get(i))
    assert len(delays) == left  # every tracked target's track was deleted after it left
    assert max(delays) <= 15, delays


def test_following_sensor(follow_runs: list[SimResult]) -> None:
    s = summary(follow_runs)
    assert s["rmse_m"] < 0.42 and s["rmse_m"] < 0.8 * s["raw_rmse_m"], s
    assert s["ospa_m"] < 0.7 and s["ospa_steady_m"] < 0.4, s
    assert s["tracked"] == N_RUNS, s
    assert s["lag_median"] <= 3 and s["lag_p90"] <= 5, s
    # a false return in the gate during a dropout can derail a track: ~1 per 250 scans
    assert s["id_switches"] <= 8 and s["false_confirmed"] <= 6, s


def test_two_hovering_targets_in_view(poi_runs: list[SimResult]) -> None:
    s = summary(poi_runs)
    assert s["rmse_m"] < 0.52 and s["rmse_m"] < 0.95 * s["raw_rmse_m"], s
    assert s["ospa_m"] < 2.0 and s["ospa_steady_m"] < 0.75, s
    assert s["tracked"] == 2 * N_RUNS, s
    assert s["id_switches"] <= 6 and s["false_confirmed"] <= 6, s


def test_false_returns_rarely_confirm() -> None:
    # Clutter only, 0.2 false returns per scan uniform over the R0 disc: confirmed false
    # tracks per scan (measured 0.002 over 2000 scans; 1 in 500 scans).
    rng = np.random.default_rng(11)
    tr = Tracker()
    sensor = RangingSensorModel(false_return_rate=0.2)
    confirmed: set[int] = set()
    n_scans = 1500
    for k in range(n_scans):
        for t in tr.step(float(k), (25.0, 25.0), sensor.sense((25.0, 25.0), np.zeros((0, 2)), rng)):
            if t.confirmed:
                confirmed.add(t.id)
    assert len(confirmed) / n_scans < 0.006
    assert tr.n_births > 200  # the clutter did start tentative tracks


@settings(deadline=None)
@given(
    rets=st.lists(
        st.tuples(
            st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.floats(0.0, 6.0)),
            st.floats(allow_nan=True, allow_infinity=True),
        ),
        max_size=80,
    ),
    pts=st.lists(st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)), max_size=5),
    var=st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.just(1e308)),
)
def test_garbage_never_raises_and_tracks_stay_finite(rets: list, pts: list, var: float) -> None:
    tr = Tracker()
    for k in range(3):
        tr.step(float(k), (25.0, 25.0), np.array(rets, dtype=float).reshape(-1, 2))
        tr.update_points(float(k), np.array(pts, dtype=float).reshape(-1, 2), np.array([[var, 0.0], [0.0, var]]))
    for t in tr.tracks:
        assert np.all(np.isfinite(t.x)) and np.all(np.isfinite(t.P))
    assert len(tr.tracks) <= tr.config.max_tracks


# -- 10 Hz scans (the sitl's OBSTACLE_DISTANCE rate) ------------------------------------------
# Measured on four batches of 3 runs of 400 scans with
# TrackerConfig.from_scenario(scan_period_s=0.1) (M = 6 of N = 8, K = 10): RMSE following
# 0.11-0.14 m, two at POIs 0.18-0.20 m; OSPA following 0.15-0.17 m, two at POIs 0.61-0.71 m
# (steady 0.17-0.22 m); confirmation lag 5-8 scans (0.5-0.8 s); no false confirmed track;
# clutter alone confirmed nothing in 6000 scans.
CFG_10HZ = TrackerConfig.from_scenario(Scenario(), scan_period_s=0.1)


def test_10hz_following_and_two_at_pois() -> None:
    follow = summary([
        simulate(100 + s, hover=True, steps=400, follow=(0, (2.0, 44.0)), sensor=SENSOR,
                 config=CFG_10HZ, scan_period_s=0.1)
        for s in range(3)
    ])
    assert follow["rmse_m"] < 0.17 and follow["ospa_m"] < 0.22, follow
    assert follow["lag_p90"] <= 15 and follow["false_confirmed"] <= 1 and follow["id_switches"] <= 3, follow
    poi = summary([
        simulate(200 + s, hover=True, steps=400, sensor_at=(24.5, 23.0), sensor=SENSOR,
                 config=CFG_10HZ, scan_period_s=0.1)
        for s in range(3)
    ])
    assert poi["rmse_m"] < 0.25 and poi["ospa_m"] < 0.9 and poi["ospa_steady_m"] < 0.3, poi
    assert poi["tracked"] == 6, poi
    assert poi["false_confirmed"] <= 1 and poi["id_switches"] <= 2, poi


def test_10hz_preset_and_clutter() -> None:
    assert (CFG_10HZ.confirm_m, CFG_10HZ.confirm_n, CFG_10HZ.max_misses) == (6, 8, 10)
    assert TrackerConfig.from_scenario(Scenario(), scan_period_s=1.0).confirm_m == 3
    with pytest.raises(ValueError, match="scan_period_s"):
        TrackerConfig.from_scenario(Scenario(), scan_period_s=0.0)
    rng = np.random.default_rng(12)
    tr = Tracker(CFG_10HZ)
    sensor = RangingSensorModel(false_return_rate=0.2)
    confirmed: set[int] = set()
    for k in range(3000):
        for t in tr.step(0.1 * k, (25.0, 25.0), sensor.sense((25.0, 25.0), np.zeros((0, 2)), rng)):
            if t.confirmed:
                confirmed.add(t.id)
    assert len(confirmed) <= 1


def test_onboard_modules_import_no_heavy_or_mavlink_packages() -> None:
    # frames, geofence, ranging, metrics and tracker run on the companion computer.
    import subprocess
    import sys

    code = (
        "import sys\n"
        "import mav_sat.onboard.frames, mav_sat.onboard.geofence, mav_sat.onboard.ranging\n"
        "import mav_sat.onboard.tracker.metrics, mav_sat.onboard.tracker\n"
        "bad = sorted({m.split('.')[0] for m in sys.modules} & "
        "{'pymavlink', 'numba', 'rerun', 'highspy', 'mavsdk', 'ray', 'torch', 'pettingzoo'})\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"onboard modules imported {out.stdout.strip()}"
