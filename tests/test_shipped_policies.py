"""The shipped policies' numbers: each file's recorded score is what it scores today.

Every ``policies/**/*.npz`` records ``evaluation = {mean_f, std_f, n_episodes, episodes_seed}``
(written by ``mav-sat train --eval-final``: greedy F on ``sample_episodes(scenario,
n_episodes, episodes_seed)``). Re-scoring on those episodes must give the same mean and std
exactly: a change to the simulator, the features, the tile hash or the episode sampler that
moves a published number fails here.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.training import evaluate_policy
from mav_sat.policy import load_policy

POLICY_DIR = Path(__file__).resolve().parents[1] / "policies"
POLICIES = sorted(POLICY_DIR.rglob("*.npz"))


def test_the_shipped_policies_are_there():
    assert len(POLICIES) >= 6, POLICIES


@pytest.mark.parametrize("path", POLICIES, ids=[p.relative_to(POLICY_DIR).as_posix() for p in POLICIES])
def test_shipped_policy_scores_its_recorded_evaluation_exactly(path):
    policy = load_policy(path)
    ev = policy.evaluation
    assert {"mean_f", "std_f", "n_episodes", "episodes_seed"} <= set(ev), ev
    episodes = sample_episodes(policy.scenario, ev["n_episodes"], ev["episodes_seed"])
    f = evaluate_policy(policy, episodes)
    assert f.size == ev["n_episodes"]
    assert float(f.mean()) == ev["mean_f"]
    assert float(f.std()) == ev["std_f"]
