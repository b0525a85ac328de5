"""The search-ceiling study of issue 15 (mav_sat.experiments.studies.search_ceiling): a path's value is
the tracked steps after its first detection, and the searches only ever improve a path."""

from __future__ import annotations

import numpy as np
import pytest

from mav_sat.experiments.studies import search_ceiling as ceil
from mav_sat.experiments.studies.scaling import CONFIGS
from mav_sat.learning.episodes import sample_episodes

SC = {c.name: c for c in CONFIGS}["n4_m4"].scenario()


def _value_by_hand(path: np.ndarray, traj: np.ndarray, target: int) -> float:
    """Per episode: fly the path (an illegal move is not flown), find the first step within R0."""
    deltas, total = SC.action_deltas_m, 0.0
    for e in range(traj.shape[0]):
        x, y = SC.agent_start_m
        for t in range(1, SC.horizon_steps + 1):
            nx, ny = x + deltas[path[t - 1], 0], y + deltas[path[t - 1], 1]
            if 0.0 <= nx <= SC.area_x_m and 0.0 <= ny <= SC.area_y_m:
                x, y = nx, ny
            if np.hypot(traj[e, t, target, 0] - x, traj[e, t, target, 1] - y) <= SC.detection_radius_m:
                total += SC.horizon_steps + 1 - t
                break
    return total / traj.shape[0]


def test_a_paths_value_is_the_steps_after_its_first_detection_and_an_illegal_move_is_not_flown() -> None:
    traj = sample_episodes(SC, 40, 3).trajectories(SC)
    rng = np.random.default_rng(0)
    paths = rng.integers(0, SC.n_actions, size=(6, SC.horizon_steps))
    paths[0] = 0  # stay at the start
    paths[1] = 6  # -x3 every step: runs into the west edge and must stay there
    got = ceil.path_values(SC, paths, traj, 0)
    want = [_value_by_hand(p, traj, 0) for p in paths]
    np.testing.assert_allclose(got, want)
    assert got[1] != got[0]  # the paths do differ, so the comparison says something
    with pytest.raises(ValueError, match="moves"):
        ceil.path_values(SC, paths[:, :-1], traj, 0)


def test_the_searches_never_return_a_worse_path_and_climbing_ends_where_no_edit_helps() -> None:
    traj = sample_episodes(SC, 150, 4).trajectories(SC)
    start = np.zeros(SC.horizon_steps, dtype=np.int64)  # stay: a poor search
    v0 = ceil.path_values(SC, start[None], traj, 0)[0]
    path, v = ceil.local_search(SC, start, traj, 0)
    assert v > v0 + 1.0 and v == pytest.approx(ceil.path_values(SC, path[None], traj, 0)[0])
    assert ceil.path_values(SC, ceil._neighbours(path, SC.n_actions), traj, 0).max() <= v + 1e-12
    again, va = ceil.anneal(SC, path, traj, 0, np.random.default_rng(1), iterations=30, batch=16)
    assert va >= v and va == pytest.approx(ceil.path_values(SC, again[None], traj, 0)[0])


def test_the_reference_rule_searches_each_target_towards_its_own_side() -> None:
    pytest.importorskip("numba", reason="the reference team's search value is compiled (the train extra)")
    from mav_sat.learning import heuristic

    parts = heuristic.particles(SC, 200)
    names = SC.action_names
    first_axis = {0: "-x", 1: "+x", 2: "-y", 3: "+y"}  # west, east, south, north
    for i, prefix in first_axis.items():
        path = ceil.base_rule_path(SC, i, parts, heuristic.DISCOUNT)
        assert names[path[0]].startswith(prefix), (i, [names[a] for a in path[:5]])


def test_a_path_reflected_to_another_side_is_worth_there_what_it_was_worth_on_its_own() -> None:
    # the episodes reflected with the path: target 0 (west) mirrored is an east target, and so on
    eps = sample_episodes(SC, 60, 8)
    traj = eps.trajectories(SC)
    path = np.random.default_rng(5).integers(0, SC.n_actions, size=SC.horizon_steps)
    v_west = ceil.path_values(SC, path[None], traj, 0)[0]
    c = SC.area_x_m / 2.0
    for dst in range(4):
        moved = (traj[:, :, 0] - c) @ ceil._SIDE_MAPS[dst].T + c  # the west target's flights, reflected
        both = np.repeat(moved[:, :, None], SC.n_targets, axis=2)
        got = ceil.path_values(SC, ceil.reflect(SC, path, 0, dst)[None], both, dst)[0]
        assert got == pytest.approx(v_west)
    np.testing.assert_array_equal(ceil.reflect(SC, ceil.reflect(SC, path, 0, 3), 3, 0), path)
    assert SC.action_names[ceil.reflect(SC, np.array([6]), 0, 2)[0]] == "-y3"  # west's -x3 is south's -y3
