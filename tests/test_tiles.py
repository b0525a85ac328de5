"""Tile coder properties: 64 active tiles, locality, a fixed function across processes."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from mav_sat.learning.features import N_FEATURES
from mav_sat.learning.tiles import TileCoder, TileCoderConfig, tile_rows, tile_rows_into


def random_state(rng):
    s = rng.uniform(0, 70, N_FEATURES)
    s[2::2] = rng.integers(0, 4, 8)  # counts
    return s


def test_exactly_64_distinct_active_tiles_one_per_tiling(rng):
    coder = TileCoder.build()
    for _ in range(100):
        rows = tile_rows(coder, random_state(rng))
        assert rows.shape == (64,) and len(set(rows.tolist())) == 64
        blocks = rows // coder.config.rows_per_tiling
        assert blocks.tolist() == list(range(64))


def test_nearby_states_share_most_tiles_far_states_few(rng):
    coder = TileCoder.build(TileCoderConfig(bits=20))
    for _ in range(50):
        s = random_state(rng)
        near = s.copy()
        near[0] += 0.5  # half a metre along x
        far = s.copy()
        far[0] += 30.0
        far[1] += 30.0
        shared_near = np.sum(tile_rows(coder, s) == tile_rows(coder, near))
        shared_far = np.sum(tile_rows(coder, s) == tile_rows(coder, far))
        assert shared_near >= 60  # a 0.5 m move crosses about 64 * 0.5 / 25 tilings
        assert shared_far == 0


def test_a_count_change_changes_every_tile(rng):
    coder = TileCoder.build(TileCoderConfig(bits=20))
    s = random_state(rng)
    t = s.copy()
    t[2] += 1
    assert np.sum(tile_rows(coder, s) == tile_rows(coder, t)) == 0


def test_loop_and_vectorised_paths_agree(rng):
    coder = TileCoder.build(TileCoderConfig(bits=9))
    out = np.empty(64, dtype=np.int64)
    h = np.empty(64, dtype=np.uint64)
    for i in range(500):
        s = random_state(rng)
        if i % 3 == 0:
            s = np.round(s)  # lattice points sit exactly on tile edges
        tile_rows_into(s, coder.inv_width, coder.thresholds, coder.mult, coder.salt, 9, h, out)
        np.testing.assert_array_equal(out, tile_rows(coder, s))


def test_hash_is_the_same_in_another_process():
    code = ("import numpy as np; from mav_sat.learning.tiles import TileCoder, tile_rows; "
            "print(tile_rows(TileCoder.build(), np.arange(18.0) * 1.7).tolist())")
    env = {"PYTHONHASHSEED": "123"}
    import os

    outs = {subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                           env={**os.environ, **env, "PYTHONHASHSEED": seed}).stdout
            for seed in ("1", "2")}
    assert len(outs) == 1
    assert outs.pop().strip() == str(tile_rows(TileCoder.build(), np.arange(18.0) * 1.7).tolist())


def test_invalid_coder_config():
    with pytest.raises(ValueError, match="bits"):
        TileCoderConfig(bits=0)
    with pytest.raises(ValueError, match="width"):
        TileCoderConfig(length_width_m=0.0)
    with pytest.raises(ValueError, match="tile hash"):
        TileCoderConfig.from_dict({**TileCoderConfig().to_dict(), "hash": "python-hash"})
