"""G and D by hand, and the quadrant state."""

from __future__ import annotations

import numpy as np
import pytest

from mav_sat.learning.features import N_FEATURES, known_targets, team_features
from mav_sat.learning.rewards import agent_rewards, detection_matrix, difference_rewards, global_reward


def rewards_for(agents, targets, r0=5.0):
    det = detection_matrix(np.array(agents, float), np.array(targets, float), r0)
    return det, int(global_reward(det)), difference_rewards(det).tolist()


def test_both_agents_on_one_target():
    det, g, d = rewards_for([[10, 10], [11, 10]], [[10, 12], [40, 40]])
    assert g == 1 and d == [0, 0]
    assert agent_rewards(det, "G").tolist() == [1, 1]


def test_split_agents_each_own_target():
    _, g, d = rewards_for([[10, 10], [40, 40]], [[10, 12], [40, 41]])
    assert g == 2 and d == [1, 1]


def test_one_agent_sees_both():
    _, g, d = rewards_for([[25, 25], [0, 0]], [[23, 25], [27, 25]])
    assert g == 2 and d == [2, 0]


def test_detection_boundary_is_inclusive():
    _, g, _ = rewards_for([[0, 0]], [[3, 4]])  # exactly 5 m
    assert g == 1
    _, g, _ = rewards_for([[0, 0]], [[3, 4.0001]])
    assert g == 0


def test_difference_reward_matches_counterfactual_definition(rng):
    for _ in range(200):
        n, m = rng.integers(1, 5), rng.integers(1, 4)
        agents, targets = rng.uniform(0, 12, (n, 2)), rng.uniform(0, 12, (m, 2))
        det = detection_matrix(agents, targets, 5.0)
        g = global_reward(det)
        for j in range(n):
            g_without_j = global_reward(np.delete(det, j, axis=0))
            assert difference_rewards(det)[j] == g - g_without_j


def test_features_by_hand():
    agents = np.array([[20.0, 20.0], [26.0, 20.0], [20.0, 14.0], [30.0, 30.0]])
    targets = np.array([[23.0, 24.0], [10.0, 10.0]])
    f = team_features(agents, targets, np.array([True, False]), empty_distance_m=-1.0)[0]
    assert f.shape == (N_FEATURES,)
    assert f[:2].tolist() == [20, 20]
    # q0 (+x, +y): the known target at distance 5 and agents 1 (dx=6, dy=0) and 3 (dist sqrt(200))
    assert f[2:6].tolist() == pytest.approx([1, 5.0, 2, (6 + np.sqrt(200)) / 2])
    # q1 (-x, +y): empty
    assert f[6:10].tolist() == [0, -1, 0, -1]
    # q2 (+x, -y): agent 2 at dx=0, dy=-6
    assert f[10:14].tolist() == [0, -1, 1, 6]
    # the unknown target does not count anywhere
    assert f[2::4].sum() == 1


def test_known_targets_shared_or_own():
    det = np.array([[True, False], [False, False]])
    assert known_targets(det, True).tolist() == [[True, False], [True, False]]
    assert known_targets(det, False).tolist() == [[True, False], [False, False]]


def test_state_size_constant_as_team_grows(rng):
    for n, m in [(2, 2), (8, 4), (16, 8)]:
        f = team_features(rng.uniform(0, 50, (n, 2)), rng.uniform(0, 50, (m, 2)), np.ones(m, bool))
        assert f.shape == (n, N_FEATURES)
