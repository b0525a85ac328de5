"""Tile coding of the 18-number state (19 with the step feature) by a fixed hash (never a visit-order table).

``n_tilings`` tilings cover the state space; tiling ``k`` is shifted by
``offset[k, d] = ((k * (2 d + 1)) mod n_tilings) / n_tilings`` tile widths along feature
``d`` (Sutton's asymmetric displacement, so tilings do not line up along diagonals). A state
``s`` falls in the tile of tiling ``k`` with integer coordinates
``c[k, d] = floor(v_d) + [v_d - floor(v_d) >= 1 - offset[k, d]]`` where ``v_d = s_d / w_d``
(this is ``floor(v_d + offset[k, d])`` in exact arithmetic, written so that it is also exact
in floating point); the tile's row in the weight table is::

    h   = salt[k] + sum_d c[k, d] * mult[d]          (mod 2**64)
    row = k * 2**bits + (fmix64(h) >> (64 - bits))

where ``mult`` and ``salt`` are constants drawn once from ``hash_seed`` by splitmix64 and
``fmix64`` is MurmurHash3's 64-bit finaliser. Each tiling owns its own block of ``2**bits``
rows, so a state always has exactly ``n_tilings`` distinct active rows. The function depends
on the state and the coder's parameters only: the same state gives the same rows in every
process, on every machine, in training and onboard.

:func:`tile_rows` is the vectorised numpy path (inference); :func:`tile_rows_into` is the
plain loop the training kernel compiles; tests hold them equal. numpy only.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar, cast

import numpy as np

from mav_sat._util.jit import HAVE_NUMBA
from mav_sat.learning.features import IS_COUNT, N_FEATURES, feature_count

F = TypeVar("F", bound=Callable[..., Any])


def _inline(fn: F) -> F:
    """``njit``, inlined into its compiled callers: no call, and no reference counting of the
    arrays passed (which costs about as much as hashing a state)."""
    if not HAVE_NUMBA:
        return fn
    import numba

    return cast(F, numba.njit(cache=True, fastmath=False, nogil=True, inline="always")(fn))


_MASK64 = (1 << 64) - 1
HASH_NAME = "lin-splitmix64-fmix64-v1"


@dataclass(frozen=True)
class TileCoderConfig:
    """Tile coder parameters (the paper's: 64 tilings, width 1 for counts, 25 m otherwise).

    Attributes:
        n_tilings: Number of tilings, each giving one active tile per state.
        count_width: Tile width along the count features.
        length_width_m: Tile width along positions and distances (m).
        bits: log2 of the rows each tiling owns in the weight table.
        hash_seed: Seed of the hash constants; part of the hash's definition.
        step_width: Tile width along the step feature (steps), or 0: the paper's 18-number state
            without it (``mav_sat.learning.features.feature_count``). With a width the state has a
            19th number, the step index of the state, and the hash has 19 dimensions.
    """

    n_tilings: int = 64
    count_width: float = 1.0
    length_width_m: float = 25.0
    bits: int = 6
    hash_seed: int = 0x5A7
    step_width: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.n_tilings, int) and 1 <= self.n_tilings <= 4096):
            raise ValueError(f"n_tilings must be an integer in [1, 4096], got {self.n_tilings!r}")
        if not (isinstance(self.bits, int) and 1 <= self.bits <= 24):
            raise ValueError(f"bits must be an integer in [1, 24], got {self.bits!r}")
        for name in ("count_width", "length_width_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a finite width > 0, got {v!r}")
        if not (math.isfinite(self.step_width) and self.step_width >= 0):
            raise ValueError(f"step_width must be a finite width >= 0 (0: no step feature), got {self.step_width!r}")

    @property
    def n_features(self) -> int:
        """Numbers in the state this coder codes: 18, or 19 with the step feature."""
        return feature_count(self.step_width > 0)

    @property
    def rows_per_tiling(self) -> int:
        return 1 << self.bits

    @property
    def n_rows(self) -> int:
        """Rows of one agent's weight table."""
        return self.n_tilings << self.bits

    def to_dict(self) -> dict[str, Any]:
        # the paper's coders keep their exact metadata (no step_width key): old files are unchanged
        return {"n_tilings": self.n_tilings, "count_width": self.count_width,
                "length_width_m": self.length_width_m, "bits": self.bits,
                "hash_seed": self.hash_seed, "hash": HASH_NAME,
                **({"step_width": self.step_width} if self.step_width > 0 else {})}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TileCoderConfig:
        d = dict(d)
        h = d.pop("hash", HASH_NAME)
        if h != HASH_NAME:
            raise ValueError(f"tile hash {h!r} is not this code's {HASH_NAME!r}")
        return cls(**d)


def _splitmix64(state: int) -> tuple[int, int]:
    state = (state + 0x9E3779B97F4A7C15) & _MASK64
    z = state
    z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & _MASK64
    z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & _MASK64
    return state, z ^ (z >> 31)


@dataclass(frozen=True)
class TileCoder:
    """The constants of a tile coder, ready for :func:`tile_rows` and the kernel."""

    config: TileCoderConfig
    inv_width: np.ndarray  # (D,) float64
    thresholds: np.ndarray  # (D, n_tilings) float64: 1 - offset, in tile widths
    mult: np.ndarray  # (D,) uint64, odd
    salt: np.ndarray  # (n_tilings,) uint64

    @classmethod
    def build(cls, config: TileCoderConfig | None = None) -> TileCoder:
        cfg = config or TileCoderConfig()
        d = cfg.n_features
        widths = np.where(IS_COUNT, cfg.count_width, cfg.length_width_m)
        if d > N_FEATURES:
            widths = np.append(widths, cfg.step_width)
        k = np.arange(cfg.n_tilings)[None, :]
        offsets = ((k * (2 * np.arange(d)[:, None] + 1)) % cfg.n_tilings) / cfg.n_tilings
        state = cfg.hash_seed & _MASK64
        draws = []
        for _ in range(d + cfg.n_tilings):
            state, z = _splitmix64(state)
            draws.append(z)
        mult = np.array([z | 1 for z in draws[:d]], dtype=np.uint64)
        salt = np.array(draws[d:], dtype=np.uint64)
        return cls(cfg, 1.0 / widths, np.ascontiguousarray(1.0 - offsets), mult, salt)

    def rows(self, state: np.ndarray) -> np.ndarray:
        return tile_rows(self, state)


_C1 = np.uint64(0xFF51AFD7ED558CCD)
_C2 = np.uint64(0xC4CEB9FE1A85EC53)
_S33 = np.uint64(33)


def tile_rows(coder: TileCoder, state: np.ndarray) -> np.ndarray:
    """Active rows of ``state`` (``coder.config.n_features`` numbers): ``(n_tilings,)`` int64, one per tiling."""
    cfg = coder.config
    v = np.asarray(state, dtype=np.float64) * coder.inv_width
    fl = np.floor(v)
    frac = v - fl
    with np.errstate(over="ignore"):
        base = np.sum(fl.astype(np.int64).astype(np.uint64) * coder.mult, dtype=np.uint64)
        up = frac[:, None] >= coder.thresholds  # (D, n_tilings)
        h = coder.salt + base + np.sum(np.where(up, coder.mult[:, None], np.uint64(0)), axis=0,
                                       dtype=np.uint64)
        h ^= h >> _S33
        h *= _C1
        h ^= h >> _S33
        h *= _C2
        h ^= h >> _S33
    local = (h >> np.uint64(64 - cfg.bits)).astype(np.int64)
    return np.arange(cfg.n_tilings, dtype=np.int64) * cfg.rows_per_tiling + local


def _tile_rows_into(
    state: np.ndarray, inv_width: np.ndarray, thresholds: np.ndarray, mult: np.ndarray,
    salt: np.ndarray, bits: int, h: np.ndarray, out: np.ndarray,
) -> None:
    n_t = thresholds.shape[1]
    base = np.uint64(0)
    for k in range(n_t):
        h[k] = salt[k]
    for d in range(state.shape[0]):
        v = state[d] * inv_width[d]
        fl = np.floor(v)
        frac = v - fl
        m = mult[d]
        base = base + np.uint64(np.int64(fl)) * m
        if frac > 0.0:  # frac == 0 (counts, lattice points, empty quadrants) moves no tiling
            for k in range(n_t):
                h[k] = h[k] + m * np.uint64(frac >= thresholds[d, k])
    shift = np.uint64(64 - bits)
    rows = np.int64(1) << np.int64(bits)
    for k in range(n_t):
        x = h[k] + base
        x = x ^ (x >> np.uint64(33))
        x = x * np.uint64(0xFF51AFD7ED558CCD)
        x = x ^ (x >> np.uint64(33))
        x = x * np.uint64(0xC4CEB9FE1A85EC53)
        x = x ^ (x >> np.uint64(33))
        out[k] = np.int64(k) * rows + np.int64(x >> shift)


tile_rows_into = _inline(_tile_rows_into)
"""Loop form of :func:`tile_rows`, writing into ``out`` (``h`` is a uint64 scratch of
``n_tilings``); compiled for the training kernel."""
