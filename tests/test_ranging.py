"""Ranging: OBSTACLE_DISTANCE decoding, conversion to the area frame, the sensor model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import common as mavlink2

from mav_sat.onboard.ranging import (
    MAV_FRAME_BODY_FRD,
    MAV_FRAME_LOCAL_NED,
    N_SECTORS,
    UINT16_MAX,
    decode_obstacle_distance,
    return_to_area,
    returns_to_points,
    sector_sigma_bearing_rad,
)
from mav_sat.sitl.sensor_model import RangingSensorModel

R0_CM = 500


def fields(distances: list[int], **kw: object) -> dict:
    d = {
        "distances": distances,
        "increment": 5,
        "increment_f": 5.0,
        "angle_offset": 0.0,
        "min_distance": 10,
        "max_distance": R0_CM,
        "frame": MAV_FRAME_LOCAL_NED,
    }
    d.update(kw)
    return d


def test_decode_hand_case() -> None:
    dist = [UINT16_MAX] * N_SECTORS
    dist[0] = 250  # north, 2.5 m
    dist[18] = 400  # east (90 deg), 4 m
    dist[36] = R0_CM + 1  # nothing in range
    dist[54] = 5  # below min_distance: invalid
    dist[60] = 600  # above max + 1: invalid
    scan = decode_obstacle_distance(**fields(dist))
    assert scan.ok
    assert scan.as_list() == [(2.5, 0.0), (4.0, math.pi / 2)]
    assert (scan.n_unknown, scan.n_no_return, scan.n_invalid) == (N_SECTORS - 5, 1, 2)
    assert scan.max_range_m == 5.0


def test_observed_sectors() -> None:
    dist = [UINT16_MAX] * N_SECTORS
    dist[0] = 250  # return at north
    dist[18] = R0_CM + 1  # looked east, nothing
    dist[36] = 3  # garbage (below min) at south: not observed
    scan = decode_obstacle_distance(**fields(dist))
    got = scan.observed_at(np.radians([1.0, 359.0, 88.0, 92.4, 180.0, 270.0, 2.6]))
    assert got.tolist() == [True, True, True, True, False, False, False]
    full = decode_obstacle_distance(**fields([R0_CM + 1] * N_SECTORS))
    assert full.observed_at(np.linspace(0, 2 * math.pi, 50)).all()
    assert not decode_obstacle_distance(**fields(dist, frame=8)).observed_at([0.0]).any()


def test_decode_pymavlink_message_and_round_trip_bytes() -> None:
    dist = [R0_CM + 1] * N_SECTORS
    dist[9] = 123  # 45 deg
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=158)
    msg = mav.obstacle_distance_encode(0, 0, dist, 5, 0, R0_CM, 0.0, 0.0, MAV_FRAME_LOCAL_NED)
    wire = msg.pack(mav)
    decoded = mavlink2.MAVLink(None).parse_char(bytearray(wire))
    for m in (msg, decoded):
        scan = decode_obstacle_distance(m)
        assert scan.ok and scan.as_list() == [(1.23, pytest.approx(math.radians(45)))]


def test_increment_rules() -> None:
    dist = [UINT16_MAX] * N_SECTORS
    dist[2] = 100
    # increment_f = 0: use the uint8 increment
    b = decode_obstacle_distance(**fields(dist, increment=10, increment_f=0.0)).returns[0, 1]
    assert b == pytest.approx(math.radians(20))
    # increment_f overrides increment; offset added; negative increment goes counter-clockwise
    f = fields(dist, increment=10, increment_f=-2.5, angle_offset=10.0)
    b = decode_obstacle_distance(**f).returns[0, 1]
    assert b == pytest.approx(math.radians(5.0))
    b = decode_obstacle_distance(**fields(dist, increment_f=-5.0)).returns[0, 1]
    assert b == pytest.approx(math.radians(350.0))
    # no increment at all: rejected
    scan = decode_obstacle_distance(**fields(dist, increment=0, increment_f=0.0))
    assert not scan.ok and len(scan) == 0 and scan.n_invalid == N_SECTORS


def test_frames() -> None:
    dist = [UINT16_MAX] * N_SECTORS
    dist[0] = 100
    assert decode_obstacle_distance(**fields(dist, frame=0)).ok  # MAV_FRAME_GLOBAL: north aligned
    assert "frame" in decode_obstacle_distance(**fields(dist, frame=8)).rejected
    assert "yaw" in decode_obstacle_distance(**fields(dist, frame=MAV_FRAME_BODY_FRD)).rejected
    scan = decode_obstacle_distance(**fields(dist, frame=MAV_FRAME_BODY_FRD), yaw_rad=math.pi / 2)
    assert scan.returns[0, 1] == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    "bad",
    [
        {"max_distance": math.nan},
        {"min_distance": 600},
        {"angle_offset": math.inf},
        {"distances": "garbage"},
        {"distances": None},
        {"max_distance": UINT16_MAX},
    ],
)
def test_bad_headers_rejected_not_raised(bad: dict) -> None:
    f = fields([100] * N_SECTORS)
    f.update(bad)
    scan = decode_obstacle_distance(**f)
    assert not scan.ok and len(scan) == 0


def test_garbage_sectors_counted() -> None:
    dist: list = [100.5, -3, math.nan, 70000, 200] + [UINT16_MAX] * 67 + [300, 300]  # 74 long
    scan = decode_obstacle_distance(**fields(dist))
    assert scan.as_list() == [(2.0, pytest.approx(math.radians(20)))]
    assert scan.n_invalid == 6  # 4 garbage + 2 beyond the 72-sector table


@settings(deadline=None)
@given(
    dist=st.lists(st.integers(0, UINT16_MAX), max_size=80),
    inc=st.integers(0, 255),
    inc_f=st.floats(allow_nan=True, allow_infinity=True, width=32),
    off=st.floats(allow_nan=True, allow_infinity=True, width=32),
    mn=st.integers(0, UINT16_MAX),
    mx=st.integers(0, UINT16_MAX),
    frame=st.integers(0, 255),
)
def test_decoder_never_raises(
    dist: list, inc: int, inc_f: float, off: float, mn: int, mx: int, frame: int
) -> None:
    scan = decode_obstacle_distance(
        distances=dist, increment=inc, increment_f=inc_f, angle_offset=off,
        min_distance=mn, max_distance=mx, frame=frame,
    )
    assert scan.returns.shape[1] == 2
    assert scan.n_unknown + scan.n_no_return + scan.n_invalid + len(scan) == len(dist)
    if len(scan):
        r, b = scan.returns[:, 0], scan.returns[:, 1]
        assert np.all(np.isfinite(scan.returns))
        assert np.all((r >= mn / 100) & (r <= mx / 100))
        assert np.all((b >= 0) & (b < 2 * math.pi))


def test_return_to_area_axes() -> None:
    own = (10.0, 20.0)
    np.testing.assert_allclose(return_to_area(own, 2.0, 0.0), [10.0, 22.0])  # north: +y
    np.testing.assert_allclose(return_to_area(own, 2.0, math.pi / 2), [12.0, 20.0], atol=1e-12)  # east: +x
    np.testing.assert_allclose(return_to_area(own, 2.0, math.pi), [10.0, 18.0], atol=1e-12)


def test_converted_covariance_small_noise_limit() -> None:
    # sigma_b -> 0: R = sigma_r^2 u u^T along the line of sight; sigma_r -> 0: cross-range r^2 sigma_b^2.
    _, R = returns_to_points((0, 0), [[4.0, math.radians(30)]], 0.5, 1e-9)
    u = np.array([math.sin(math.radians(30)), math.cos(math.radians(30))])
    np.testing.assert_allclose(R[0], 0.25 * np.outer(u, u), atol=1e-12)
    _, R = returns_to_points((0, 0), [[4.0, 0.0]], 1e-9, 0.01)
    np.testing.assert_allclose(R[0], np.diag([16 * 1e-4, 0.0]), rtol=1e-3, atol=1e-6)  # + O(r^2 sb^4)


@pytest.mark.parametrize("sb", [sector_sigma_bearing_rad(5.0), 0.1, 0.3])
def test_converted_measurements_unbiased_and_consistent(sb: float) -> None:
    # Monte Carlo around a fixed truth: the debiased points are unbiased and the normalised
    # estimation error squared (NEES) is ~2 (2 dof), even at 0.3 rad bearing noise. At the
    # operating point (5 deg sectors) R also matches the sample covariance to 2 %.
    rng = np.random.default_rng(7)
    r_true, b_true, sr = 4.0, math.radians(60), 0.5
    n = 100_000
    meas = np.column_stack([r_true + rng.normal(0, sr, n), b_true + rng.normal(0, sb, n)])
    pts, R = returns_to_points((1.0, 2.0), meas, sr, sb)
    err = pts - return_to_area((1.0, 2.0), r_true, b_true)
    np.testing.assert_allclose(err.mean(axis=0), 0.0, atol=0.01)
    nees = np.einsum("ki,kij,kj->k", err, np.linalg.inv(R), err).mean()
    assert 1.95 < nees < 2.15
    if sb < 0.05:
        np.testing.assert_allclose(R.mean(axis=0), np.cov(err.T), rtol=0.02, atol=0.002)


def test_sector_sigma() -> None:
    assert sector_sigma_bearing_rad(5.0) == pytest.approx(math.radians(5) / math.sqrt(12))


def test_sensor_model_statistics() -> None:
    rng = np.random.default_rng(3)
    m = RangingSensorModel(sigma_range_m=0.5, dropout_prob=0.1, false_return_rate=0.0)
    own = np.array([25.0, 25.0])
    tgt = own + [3.0 * math.sin(1.0), 3.0 * math.cos(1.0)]  # 3 m at bearing 1 rad
    rets = [m.sense(own, [tgt], rng) for _ in range(4000)]
    got = np.concatenate(rets)
    assert len(got) / 4000 == pytest.approx(0.9, abs=0.02)
    assert got[:, 0].mean() == pytest.approx(3.0, abs=0.03)
    assert got[:, 0].std() == pytest.approx(0.5, abs=0.03)
    # bearing quantised to the 5 deg sector centre containing 1 rad (57.3 deg -> 55 deg)
    np.testing.assert_allclose(got[:, 1], math.radians(55.0))
    # out of range: nothing
    assert len(m.sense(own, [own + [0.0, 5.5]], rng)) == 0


def test_sensor_model_false_returns_and_one_per_sector() -> None:
    rng = np.random.default_rng(4)
    m = RangingSensorModel(false_return_rate=2.0, dropout_prob=0.0)
    n = [len(m.sense((0, 0), np.zeros((0, 2)), rng)) for _ in range(3000)]
    assert np.mean(n) == pytest.approx(2.0, abs=0.1)  # few sector collisions at 2 per scan
    # two targets in the same sector: the nearest wins
    got = RangingSensorModel(sigma_range_m=0.0, dropout_prob=0.0, false_return_rate=0.0).sense(
        (0, 0), [[0.0, 4.0], [0.0, 2.0]], rng
    )
    assert got.tolist() == [[2.0, 0.0]]


def test_sensor_model_encode_decode_round_trip() -> None:
    rng = np.random.default_rng(5)
    m = RangingSensorModel()
    own, tgts = (10.0, 10.0), [[12.0, 11.0], [8.0, 7.0], [30.0, 30.0]]
    for _ in range(50):
        seed = int(rng.integers(1 << 30))
        direct = m.sense(own, tgts, np.random.default_rng(seed))
        f = m.obstacle_distance_fields(own, tgts, np.random.default_rng(seed))
        scan = decode_obstacle_distance(**f)
        assert scan.ok and scan.n_invalid == 0
        np.testing.assert_allclose(scan.returns, direct, atol=1e-9)


def test_sensor_model_validation() -> None:
    with pytest.raises(ValueError, match="sector_deg"):
        RangingSensorModel(sector_deg=7.0)
    with pytest.raises(ValueError, match="dropout_prob"):
        RangingSensorModel(dropout_prob=1.5)
