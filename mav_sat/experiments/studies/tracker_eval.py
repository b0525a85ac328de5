"""Tracking evaluation harness: the paper's two targets past a fixed or a following sensor.

Library code (like a conformance suite) so the tests and ``tools/bench_decision.py`` run
the very same simulation. Not used by the controller. Deterministic for a given seed.

Targets: the paper's Fig. 3 example, ``[x, vx, y, vy] = [0, 0.69, 47, -0.72]`` and
``[50, -0.78, 4, 0.62]`` (about 1 m/s), POIs ``[21, 25]`` and ``[28, 21]``; with
``hover=True`` each stops at its POI, otherwise it flies on along its straight line.

Figures (see :func:`summary`): position RMSE over steps where a visible target has a
confirmed track within 3 m ("raw": the converted return nearest the target, no filter);
OSPA (c = 5 m, p = 2) between confirmed tracks within R0 and targets within R0 at each
step where either exists; "steady" OSPA leaves out steps within ``confirm_n`` scans of a
target entering view; confirmation lag (scans from first in view to first confirmed
track on it); id switches (extra track ids matched to one target); confirmed tracks that
never matched a target.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from mav_sat.onboard.ranging import returns_to_points
from mav_sat.onboard.tracker.config import TrackerConfig
from mav_sat.onboard.tracker.metrics import ospa
from mav_sat.onboard.tracker.tracker import Tracker
from mav_sat.sitl.sensor_model import RangingSensorModel

__all__ = [
    "PAPER_STARTS",
    "PAPER_VELS",
    "PAPER_POIS",
    "LATTICE_MOVES",
    "SimResult",
    "truth_at",
    "simulate",
    "summary",
]

PAPER_STARTS = np.array([[0.0, 47.0], [50.0, 4.0]])
PAPER_VELS = np.array([[0.69, -0.72], [-0.78, 0.62]])
PAPER_POIS = np.array([[21.0, 25.0], [28.0, 21.0]])
#: The paper's actions: stay, +-1 m and +-3 m along x or y.
LATTICE_MOVES = np.array(
    [[0, 0], [1, 0], [3, 0], [0, 1], [0, 3], [-1, 0], [-3, 0], [0, -1], [0, -3]], dtype=np.float64
)

FloatArray = NDArray[np.float64]


def truth_at(t_s: float, hover: bool) -> FloatArray:
    """True positions of the paper's two targets at ``t_s`` (area frame, m), ``(2, 2)``."""
    if not hover:
        return PAPER_STARTS + PAPER_VELS * t_s
    d = PAPER_POIS - PAPER_STARTS
    dist = np.linalg.norm(d, axis=1, keepdims=True)
    speed = np.linalg.norm(PAPER_VELS, axis=1, keepdims=True)
    return PAPER_STARTS + d / dist * np.minimum(speed * t_s, dist)


@dataclass
class SimResult:
    """Per-run raw material for :func:`summary`."""

    sq_errors: list[float] = field(default_factory=list)
    raw_sq_errors: list[float] = field(default_factory=list)
    ospa: list[float] = field(default_factory=list)
    ospa_steady: list[float] = field(default_factory=list)
    confirm_lag: dict[int, int] = field(default_factory=dict)
    ids_per_target: dict[int, set[int]] = field(default_factory=dict)
    left_at: dict[int, int] = field(default_factory=dict)
    deleted_after_leaving: dict[int, int] = field(default_factory=dict)
    confirmed_false: int = 0


def simulate(
    seed: int,
    hover: bool,
    steps: int,
    sensor_at: tuple[float, float] | None = None,
    follow: tuple[int, tuple[float, float]] | None = None,
    sensor: RangingSensorModel | None = None,
    config: TrackerConfig | None = None,
    scan_period_s: float = 1.0,
) -> SimResult:
    """Run a :class:`Tracker` for ``steps`` scans, ``scan_period_s`` apart.

    Args:
        seed: seeds the sensor model's ``np.random.Generator``.
        hover: targets stop at their POI (else fly on).
        sensor_at: fixed sensor position (area frame, m), or
        follow: ``(target_index, start)``: each step the sensor takes the lattice move
            (:data:`LATTICE_MOVES`) that brings it closest to that target's true position.
        sensor: the sensor model (default :class:`RangingSensorModel` defaults).
        config: tracker config (default ``TrackerConfig(sensor_range_m=R0)``).
        scan_period_s: time between scans (s); a following sensor still makes one lattice
            move per second (at the first scan of each second).
    """
    if (sensor_at is None) == (follow is None):
        raise ValueError("give exactly one of sensor_at (fixed sensor) or follow (moving sensor)")
    sensor = sensor if sensor is not None else RangingSensorModel()
    cfg = config if config is not None else TrackerConfig(sensor_range_m=sensor.max_range_m)
    rng = np.random.default_rng(seed)
    tr = Tracker(cfg)
    start = sensor_at if sensor_at is not None else follow[1]  # type: ignore[index]
    own = np.array(start, dtype=np.float64)
    res = SimResult()
    first_seen: dict[int, int] = {}
    owner: dict[int, int] = {}  # track id -> target index it matched (-1: none)
    per_second = max(1, round(1.0 / scan_period_s))
    for k in range(steps):
        t_s = k * scan_period_s
        X = truth_at(t_s, hover)
        if follow is not None and k % per_second == 0:
            cand = own + LATTICE_MOVES
            own = cand[np.argmin(np.linalg.norm(cand - X[follow[0]], axis=1))]
        returns = sensor.sense(own, X, rng)
        tracks = tr.step(t_s, own, returns)
        vis = np.linalg.norm(X - own, axis=1) <= sensor.max_range_m
        conf = [t for t in tracks if t.confirmed]
        est = np.array([t.pos_area for t in conf]).reshape(-1, 2)
        near = np.linalg.norm(est - own, axis=1) <= sensor.max_range_m
        for i in range(len(X)):
            if vis[i]:
                first_seen.setdefault(i, k)
            elif i in first_seen and i not in res.left_at:
                res.left_at[i] = k
        if vis.any() or near.any():
            o = ospa(est[near], X[vis], cutoff_m=5.0, p=2)
            res.ospa.append(o)
            if all(k - first_seen[int(i)] >= cfg.confirm_n for i in np.flatnonzero(vis)):
                res.ospa_steady.append(o)
        z, _ = returns_to_points(own, returns, sensor.sigma_range_m, sensor.sigma_bearing_rad)
        for i in (int(v) for v in np.flatnonzero(vis)):
            if len(z):
                dz = np.linalg.norm(z - X[i], axis=1)
                if dz.min() < 3.0:
                    res.raw_sq_errors.append(float(dz.min() ** 2))
            if not conf:
                continue
            d = np.linalg.norm(est - X[i], axis=1)
            j = int(np.argmin(d))
            if d[j] < 3.0:
                res.sq_errors.append(float(d[j] ** 2))
                res.confirm_lag.setdefault(i, k - first_seen[i])
                res.ids_per_target.setdefault(i, set()).add(conf[j].id)
                owner.setdefault(conf[j].id, i)
        for t in conf:
            if t.id not in owner and np.min(np.linalg.norm(X - t.pos_area, axis=1)) > 3.0:
                owner[t.id] = -1
        for i, k_left in res.left_at.items():
            ids = res.ids_per_target.get(i, set())
            if i not in res.deleted_after_leaving and ids and not any(t.id in ids for t in tracks):
                res.deleted_after_leaving[i] = k - k_left
    res.confirmed_false = sum(1 for v in owner.values() if v == -1)
    return res


def summary(results: list[SimResult]) -> dict[str, float]:
    """Pooled figures over runs (module docstring)."""
    sq = [e for r in results for e in r.sq_errors]
    raw = [e for r in results for e in r.raw_sq_errors]
    lags = [v for r in results for v in r.confirm_lag.values()]
    steady = [o for r in results for o in r.ospa_steady]
    return {
        "rmse_m": math.sqrt(float(np.mean(sq))) if sq else math.nan,
        "raw_rmse_m": math.sqrt(float(np.mean(raw))) if raw else math.nan,
        "ospa_m": float(np.mean([o for r in results for o in r.ospa])),
        "ospa_steady_m": float(np.mean(steady)) if steady else math.nan,
        "lag_median": float(np.median(lags)) if lags else math.nan,
        "lag_p90": float(np.percentile(lags, 90)) if lags else math.nan,
        "tracked": len(lags),
        "id_switches": sum(len(s) - 1 for r in results for s in r.ids_per_target.values()),
        "false_confirmed": sum(r.confirmed_false for r in results),
    }
