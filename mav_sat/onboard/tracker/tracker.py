"""The :class:`Tracker`: predict, convert, gate, associate, update, initiate, delete.

One call per own scan (:meth:`Tracker.step`), plus optional fusion of peers' reported
target positions (:meth:`Tracker.update_points`) and coasting without a scan
(:meth:`Tracker.predict`, e.g. while the sensor is lost). All tracks are kept at the
tracker's current time; time never goes backwards.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from mav_sat.onboard.ranging import DecodedScan, returns_to_points
from mav_sat.onboard.tracker.associator import gnn_associate, mahalanobis_d2
from mav_sat.onboard.tracker.config import TrackerConfig
from mav_sat.onboard.tracker.deleter import deletion_reason
from mav_sat.onboard.tracker.initiator import initiate, record_scan
from mav_sat.onboard.tracker.models import cv_process_noise, cv_transition
from mav_sat.onboard.tracker.track import Track, TrackSource, TrackState
from mav_sat.onboard.tracker.updater import fuse_measurements, update_track

__all__ = ["Tracker"]

log = logging.getLogger(__name__)
FloatArray = NDArray[np.float64]

#: Peer points farther than this from the area origin, or with a variance above
#: ``_MAX_POINT_VARIANCE_M2`` (a 10 km std), are garbage, not information; both bounds also
#: keep the 2x2 arithmetic far from overflow.
_MAX_POINT_ABS_M = 1e7
_MAX_POINT_VARIANCE_M2 = 1e8


class Tracker:
    """Multi-target tracker on range/bearing returns (converted-measurement KF, GNN, M-of-N).

    Example::

        tracker = Tracker(TrackerConfig.from_scenario(scenario))
        tracks = tracker.step(t_s, own_pos_area, decoded_scan.returns)
        targets = [t.pos_area for t in tracks if t.confirmed]

    Attributes (read-only counters):
        time_s: current time of every track (None before the first call).
        n_rejected_returns: returns dropped as non-finite, negative range, range beyond
            ``sensor_range_m + 3 sigma_range_m``, or beyond ``max_returns`` per scan.
        n_rejected_points: peer points dropped (non-finite, covariance not positive definite).
        n_rejected_scans: ``DecodedScan`` messages rejected by the decoder, coasted over.
        n_births, n_deaths: tracks created and deleted so far.
    """

    def __init__(self, config: TrackerConfig | None = None) -> None:
        if config is None:
            config = TrackerConfig()
        if not isinstance(config, TrackerConfig):
            raise ValueError(f"Tracker needs a TrackerConfig, got {type(config).__name__}")
        self.config = config
        self._gate_d2 = config.gate_d2
        self._visible_r2 = (config.sensor_range_m - config.visibility_margin_m) ** 2
        # a return farther than R0 plus 3 range sigmas is not from this sensor
        self._max_return_range_m = config.sensor_range_m + 3.0 * config.sigma_range_m
        self._tracks: list[TrackState] = []
        self._next_id = 0
        self._time_s: float | None = None
        self._dt_cache: tuple[float, FloatArray, FloatArray] | None = None
        self.n_rejected_returns = 0
        self.n_rejected_points = 0
        self.n_rejected_scans = 0
        self.n_births = 0
        self.n_deaths = 0

    # -- public API -------------------------------------------------------------------------
    @property
    def time_s(self) -> float | None:
        return self._time_s

    @property
    def tracks(self) -> list[Track]:
        """Snapshots of all live tracks (tentative and confirmed), by id."""
        t = self._time_s if self._time_s is not None else math.nan
        return [st.snapshot(t) for st in self._tracks]

    @property
    def confirmed_tracks(self) -> list[Track]:
        return [t for t in self.tracks if t.confirmed]

    def reset(self) -> None:
        """Forget every track and the clock (ids keep increasing)."""
        self._tracks.clear()
        self._time_s = None

    def predict(self, time_s: float) -> list[Track]:
        """Coast every track to ``time_s`` without a scan (no miss is counted)."""
        t = self._check_time(time_s)
        self._predict_to(t)
        self._delete(t)
        return self.tracks

    def step(
        self,
        time_s: float,
        own_pos_area: ArrayLike,
        returns: ArrayLike | DecodedScan,
    ) -> list[Track]:
        """Process one own scan.

        Args:
            time_s: scan time (s), not earlier than the previous call.
            own_pos_area: own ``(x_m, y_m)`` in the area frame when the scan was taken.
            returns: ``(K, 2)`` array-like of ``(range_m, bearing_rad)`` (bearing clockwise
                from north), or a :class:`~mav_sat.onboard.ranging.DecodedScan`. Non-finite rows,
                negative ranges and ranges beyond ``sensor_range_m + 3 sigma_range_m`` are
                dropped and counted. An empty scan is a scan in which nothing was seen
                (tracks expected visible get a miss); if the sensor produced no scan at
                all, call :meth:`predict` instead. With a ``DecodedScan`` a track counts a
                miss only if its predicted bearing fell in a sector the sensor observed
                (unknown / garbled sectors say nothing), and a rejected scan
                (``scan.ok`` False) is treated as no scan: :meth:`predict`.

        Returns:
            Snapshots of all live tracks after the update.

        Raises:
            ValueError: ``time_s`` not finite or earlier than the previous call, or
                ``own_pos_area`` not two finite numbers.
        """
        cfg = self.config
        t = self._check_time(time_s)
        p = self._check_pos(own_pos_area)
        scan = returns if isinstance(returns, DecodedScan) else None
        if scan is not None and not scan.ok:
            self.n_rejected_scans += 1
            return self.predict(t)
        rb = self._clean_returns(returns)
        self._predict_to(t)
        z, R = returns_to_points(p, rb, cfg.sigma_range_m, cfg.sigma_bearing_rad)

        # Which tracks should the sensor see? (prior positions, before the update)
        dxy = [(st.kf.x[0, 0] - p[0], st.kf.x[2, 0] - p[1]) for st in self._tracks]
        visible = [dx * dx + dy * dy <= self._visible_r2 for dx, dy in dxy]
        if scan is not None and any(visible):
            looked = scan.observed_at([math.atan2(dx, dy) for dx, dy in dxy])
            visible = [v and bool(o) for v, o in zip(visible, looked, strict=True)]
        hit, unclaimed, _ = self._associate_update(z, R, t)
        for st, seen, h in zip(self._tracks, visible, hit, strict=True):
            st.detected = h
            if h:
                st.hits += 1
                record_scan(st, True, cfg)
            elif seen:
                record_scan(st, False, cfg)
        for j in unclaimed:
            self._birth(z[j], R[j], t, source="own", confirmed=False)
        self._delete(t)
        return self.tracks

    def update_points(
        self,
        time_s: float,
        points_area: ArrayLike,
        covs_area: ArrayLike,
        *,
        source_ids: ArrayLike | None = None,
        initiate: bool = True,
        confirmed: bool = True,
    ) -> list[int]:
        """Fuse area-frame point measurements from other sources (peers' target estimates).

        Each covariance is first multiplied by ``peer_covariance_scale``. The points are
        gated against the tracks' priors and assigned by GNN separately for each source
        (``source_ids``), so a track takes at most one point per source; a track's points
        from several sources are fused into one update (``updater``). Points that no
        track gates start tracks; a later source's point that gates such a new track
        updates it instead of starting another. Peer points do not count as scans for
        M-of-N or misses (a peer's report says nothing about what this sensor saw), but
        they keep tracks alive (``max_coast_s``) and shrink their covariance.

        Args:
            time_s: time the points refer to (s), not earlier than the previous call.
            points_area: ``(K, 2)`` positions ``(x_m, y_m)``.
            covs_area: ``(K, 2, 2)`` position covariances (m^2), or ``(2, 2)`` for all.
                Points with a non-finite value or a covariance that is not symmetric
                positive definite are dropped and counted, as are points beyond 1e7 m or
                with a variance above 1e8 m^2.
            source_ids: ``(K,)`` integer source of each point (e.g. the peer's sysid);
                default: all from one source. Pass all peers' points in one call.
            initiate: create tracks for points no track gates.
            confirmed: tracks so created start confirmed (the peer's tracker has already
                confirmed them).

        Returns:
            For each input point, the id of the track it updated or created, or -1 when
            it did neither (rejected, outside every gate with ``initiate=False``, inside a
            gate but lost the assignment, or ``max_tracks`` reached). Read :attr:`tracks`
            for the tracks themselves.
        """
        t = self._check_time(time_s)
        z, R, src, kept, n_in = self._clean_points(points_area, covs_area, source_ids)
        self._predict_to(t)
        ids = [-1] * n_in
        _, unclaimed, pairs = self._associate_update(z, R, t, groups=src)
        for i, j in pairs:
            ids[kept[j]] = self._tracks[i].id
        if initiate:
            for j, track_id in self._initiate_from_points(z, R, src, unclaimed, t, confirmed):
                ids[kept[j]] = track_id
        self._delete(t)
        return ids

    def _initiate_from_points(self, z: FloatArray, R: FloatArray, src: np.ndarray, unclaimed: Iterable[int],
                              t: float, confirmed: bool) -> list[tuple[int, int]]:
        """Tracks from the points no track claimed: ``(point index, track id)`` of each point
        that started a track or joined one started in this call by another source."""
        out: list[tuple[int, int]] = []
        newborn: list[tuple[TrackState, set[int]]] = []
        for j in unclaimed:
            s_j = int(src[j])
            joined = None
            for st, sources in newborn:
                if s_j not in sources and self._gates(st, z[j], R[j]):
                    joined = (st, sources)
                    break
            if joined is not None:
                update_track(joined[0], z[j], R[j], t)
                joined[1].add(s_j)
                out.append((j, joined[0].id))
            elif self._birth(z[j], R[j], t, source="peer", confirmed=confirmed):
                newborn.append((self._tracks[-1], {s_j}))
                out.append((j, self._tracks[-1].id))
        return out

    def _gates(self, st: TrackState, z: FloatArray, R: FloatArray) -> bool:
        """Whether point ``z`` (covariance ``R``) falls in ``st``'s gate."""
        z_pred = st.kf.x[[0, 2], 0][None]
        S_pred = st.kf.P[np.ix_([0, 2], [0, 2])][None]
        d2, _ = mahalanobis_d2(z_pred, S_pred, z[None], R[None])
        return bool(d2[0, 0] <= self._gate_d2)

    # -- pipeline pieces ------------------------------------------------------------------
    def _predict_to(self, t: float) -> None:
        if self._time_s is None:
            self._time_s = t
            return
        dt = t - self._time_s
        self._time_s = max(t, self._time_s)
        if dt <= 0.0 or not self._tracks:
            return
        if self._dt_cache is None or self._dt_cache[0] != dt:
            self._dt_cache = (dt, cv_transition(dt), cv_process_noise(dt, self.config.accel_psd_m2_s3))
        _, F, Q = self._dt_cache
        for st in self._tracks:
            # x = F x ; P = F P F^T + Q
            st.kf.predict(F=F, Q=Q)
            st.detected = False  # until an own return at the new time updates it

    def _associate_update(
        self, z: FloatArray, R: FloatArray, t: float, groups: NDArray[np.int64] | None = None
    ) -> tuple[list[bool], list[int], list[tuple[int, int]]]:
        """Gate + GNN (per group) + KF update (one fused update per track). Returns (hit
        per track, unclaimed measurement indices outside every gate, (track index,
        measurement index) pairs)."""
        n_t = len(self._tracks)
        hit = [False] * n_t
        if z.shape[0] == 0:
            return hit, [], []
        if n_t == 0:
            return hit, list(range(z.shape[0])), []
        # H x and H P H^T: H picks the (x, y) rows and columns, i.e. every other one
        z_pred = np.array([st.kf.x[::2, 0] for st in self._tracks])
        S_pred = np.array([st.kf.P[::2, ::2] for st in self._tracks])
        assoc = gnn_associate(z_pred, S_pred, z, R, self._gate_d2, groups)
        pairs = [(int(i), int(j)) for i, j in assoc.pairs]
        per_track: dict[int, list[int]] = {}
        for i, j in pairs:
            per_track.setdefault(i, []).append(j)
        for i, js in per_track.items():
            zi, Ri = (z[js[0]], R[js[0]]) if len(js) == 1 else fuse_measurements(z[js], R[js])
            update_track(self._tracks[i], zi, Ri, t)
            hit[i] = True
        claimed_by_gate: NDArray[np.bool_] = np.any(assoc.in_gate, axis=0)
        unclaimed = [int(j) for j in assoc.unassigned_measurements if not claimed_by_gate[j]]
        return hit, unclaimed, pairs

    def _birth(self, z: FloatArray, R: FloatArray, t: float, source: TrackSource, confirmed: bool) -> bool:
        if len(self._tracks) >= self.config.max_tracks:
            log.debug("track birth dropped: max_tracks=%d reached", self.config.max_tracks)
            return False
        self._tracks.append(initiate(self._next_id, z, R, t, self.config, source, confirmed))
        self._next_id += 1
        self.n_births += 1
        return True

    def _delete(self, t: float) -> None:
        keep = []
        for st in self._tracks:
            why = deletion_reason(st, t, self.config)
            if why:
                log.debug("track %d deleted at %.3f s: %s", st.id, t, why)
                self.n_deaths += 1
            else:
                keep.append(st)
        self._tracks = keep

    # -- boundary checks ------------------------------------------------------------------
    def _check_time(self, time_s: Any) -> float:
        try:
            t = float(time_s)
        except (TypeError, ValueError):
            raise ValueError(f"time_s must be a finite number of seconds, got {time_s!r}") from None
        if not math.isfinite(t):
            raise ValueError(f"time_s must be a finite number of seconds, got {time_s!r}")
        if self._time_s is not None and t < self._time_s - self.config.time_tolerance_s:
            raise ValueError(
                f"time_s {t!r} is earlier than the tracker's time {self._time_s!r}; the tracker "
                "does not retrodict: pass non-decreasing times, or reset() after a clock jump"
            )
        return t

    @staticmethod
    def _check_pos(own_pos_area: Any) -> FloatArray:
        try:
            p = np.asarray(own_pos_area, dtype=np.float64).reshape(2)
        except (TypeError, ValueError):
            raise ValueError(f"own_pos_area must be (x_m, y_m), got {own_pos_area!r}") from None
        if not np.all(np.isfinite(p)):
            raise ValueError(f"own_pos_area must be finite, got {own_pos_area!r}")
        return p

    def _clean_returns(self, returns: Any) -> FloatArray:
        if isinstance(returns, DecodedScan):
            returns = returns.returns
        try:
            rb = np.asarray(returns, dtype=np.float64).reshape(-1, 2)
        except (TypeError, ValueError):
            raise ValueError(
                f"returns must be (K, 2) (range_m, bearing_rad) pairs, got {returns!r:.80}"
            ) from None
        keep = np.isfinite(rb).all(axis=1) & (rb[:, 0] >= 0) & (rb[:, 0] <= self._max_return_range_m)
        rb = rb[keep]
        n_bad = int((~keep).sum())
        if rb.shape[0] > self.config.max_returns:
            n_bad += rb.shape[0] - self.config.max_returns
            rb = rb[: self.config.max_returns]
        self.n_rejected_returns += n_bad
        return rb

    def _clean_points(
        self, points_area: Any, covs_area: Any, source_ids: Any
    ) -> tuple[FloatArray, FloatArray, NDArray[np.int64], NDArray[np.int64], int]:
        """Valid points, their scaled covariances, their sources, their input indices, and
        the number of input points."""
        try:
            z = np.asarray(points_area, dtype=np.float64).reshape(-1, 2)
            R = np.asarray(covs_area, dtype=np.float64)
            R = np.repeat(R[None], z.shape[0], axis=0) if R.shape == (2, 2) else R.reshape(-1, 2, 2)
            src = (
                np.zeros(z.shape[0], dtype=np.int64)
                if source_ids is None
                else np.asarray(source_ids, dtype=np.int64).reshape(-1)
            )
        except (TypeError, ValueError, OverflowError):
            raise ValueError(
                "points_area must be (K, 2), covs_area (K, 2, 2) or (2, 2) and source_ids (K,) "
                f"integers, got shapes {np.shape(points_area)}, {np.shape(covs_area)} and "
                f"{np.shape(source_ids)}"
            ) from None
        if R.shape[0] != z.shape[0] or src.shape[0] != z.shape[0]:
            raise ValueError(
                f"got {z.shape[0]} points, {R.shape[0]} covariances and {src.shape[0]} source ids"
            )
        a, b, c, d = R[:, 0, 0], R[:, 0, 1], R[:, 1, 0], R[:, 1, 1]
        with np.errstate(invalid="ignore", over="ignore"):
            # finite, symmetric (to rounding), positive definite; NaN fails every comparison
            ok = (
                (np.abs(z) <= _MAX_POINT_ABS_M).all(axis=1)
                & np.isfinite(R).all(axis=(1, 2))
                & (a > 0)
                & (d > 0)
                & (a <= _MAX_POINT_VARIANCE_M2)
                & (d <= _MAX_POINT_VARIANCE_M2)
                & (a * d - b * c > 0)
                & (np.abs(b - c) <= 1e-9 * (np.abs(b) + np.abs(c)) + 1e-12)
            )
        self.n_rejected_points += int((~ok).sum())
        return z[ok], R[ok] * self.config.peer_covariance_scale, src[ok], np.flatnonzero(ok), z.shape[0]
