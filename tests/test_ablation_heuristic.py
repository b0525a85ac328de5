"""The hand-written reference team of the beyond ablation (mav_sat.learning.heuristic): its
geometry, its score against P1 and a stay-put team, and its row in the ablation."""

from __future__ import annotations

import numpy as np
import pytest

from mav_sat.experiments.studies import ablation
from mav_sat.experiments.studies.scaling import CONFIGS
from mav_sat.learning.episodes import sample_episodes

pytest.importorskip("numba", reason="the reference team is compiled (the train extra)")

from mav_sat.learning import heuristic  # noqa: E402

N4_M4 = {c.name: c for c in CONFIGS}["n4_m4"]


@pytest.mark.parametrize(("dx", "dy"), [(0.0, 0.0), (3.0, 3.0), (12.0, 1.0), (-2.0, 9.0), (7.0, -7.5), (0.0, 20.0)])
def test_l1_distance_to_the_detection_disc_matches_a_brute_force_minimum(dx: float, dy: float) -> None:
    r = 5.0
    ang = np.linspace(0.0, 2.0 * np.pi, 20001)
    rad = np.linspace(0.0, r, 201)[:, None]
    brute = (np.abs(dx + rad * np.cos(ang)) + np.abs(dy + rad * np.sin(ang))).min()
    assert heuristic._l1_to_disc(dx, dy, r) == pytest.approx(brute, abs=0.05)  # the grid step


def test_the_team_scores_below_p1_on_every_episode_and_far_above_staying_put() -> None:
    from mav_sat.optimal import solve_episodes

    sc = N4_M4.scenario()
    ep = sample_episodes(sc, 8, 5)
    f, first = heuristic.heuristic_scores(sc, ep, n_particles=200)
    p1 = solve_episodes(sc, ep, method="auto", time_limit_s=2.0, threads=1).per_episode_f
    assert np.all(f <= p1)  # P1 is the optimum of the same objective on the same episodes
    # every target found, then tracked: F is at most, and nearly all of, the steps after each first
    # detection (a track may lose a step when a target turns at its POI)
    assert np.all(first <= sc.horizon_steps)
    after = (sc.horizon_steps + 1 - first).sum(axis=1)
    assert np.all(f <= after) and f.sum() >= 0.98 * after.sum()
    traj = ep.trajectories(sc)  # a team that stays at the start detects only what flies past it
    stay = (np.linalg.norm(traj[:, 1:] - np.array(sc.agent_start_m), axis=-1) <= sc.detection_radius_m).sum((1, 2))
    assert f.mean() > stay.mean() + 30


def test_the_belief_seed_and_the_rollout_change_the_team_and_bad_arguments_are_refused() -> None:
    sc = N4_M4.scenario()
    ep = sample_episodes(sc, 6, 11)
    a, _, acts = heuristic.heuristic_flights(sc, ep, n_particles=100, seed=1)
    again, _, acts_again = heuristic.heuristic_flights(sc, ep, n_particles=100, seed=1)
    np.testing.assert_array_equal(a, again)
    np.testing.assert_array_equal(acts, acts_again)
    # another belief seed, and the rollout, each make the team fly other actions
    _, _, other_seed = heuristic.heuristic_flights(sc, ep, n_particles=100, seed=2)
    b, _, rolled = heuristic.heuristic_flights(sc, ep, n_particles=100, seed=1, rollout=True)
    assert b.shape == a.shape and np.all(b >= 0)
    assert np.any(other_seed != acts) and np.any(rolled != acts)
    with pytest.raises(ValueError, match="n_particles"):
        heuristic.heuristic_scores(sc, ep, n_particles=0)
    with pytest.raises(ValueError, match="discount"):
        heuristic.heuristic_scores(sc, ep, discount=1.5)


def test_the_reference_row_runs_through_the_beyond_tasks(tmp_path) -> None:
    name = "reference heuristic (hand-written, not learned)"
    tasks = ablation.beyond_tasks([name], ["n4_m4"], [1], policy_dir=tmp_path)
    task = tasks[1]
    assert task.payload["method"] == ablation.HEURISTIC
    small = {**task.payload, "config": {**task.payload["config"], "eval_episodes": 4},
             "train": {"n_particles": 50}}
    out = ablation.beyond_task(small).metrics
    assert out["variant"] == name and out["episodes"] == 0 and out["policy"] is None
    assert 0 < out["mean_f"] <= N4_M4.scenario().max_f and 1 <= out["first_detection_mean"] <= 31


def test_demonstrations_replay_through_the_training_kernel_exactly() -> None:
    from mav_sat.learning import qlearning
    from mav_sat.learning.guided import demo_uniforms
    from mav_sat.learning.kernel_args import kernel_args
    from mav_sat.learning.methods import configs_for
    from mav_sat.learning.training import Trainer

    sc = N4_M4.scenario()
    ep = sample_episodes(sc, 12, 3)
    f, _, act = heuristic.heuristic_flights(sc, ep, n_particles=100)
    cfg, coder = configs_for("scaled", sc, seed=1)
    trainer = Trainer(sc, cfg, coder)
    out = np.empty(len(ep))
    qlearning.train_chunk(trainer.fresh_state().weights, ep.trajectories(sc), demo_uniforms(sc, act), 0,
                          *kernel_args(sc, trainer.coder, cfg).train, out)
    np.testing.assert_array_equal(out, f)  # the kernel flew the team's actions, step for step
    bad = act.copy()
    bad[:, :9, 0] = 6  # -x3 nine times from x = 25 m: the ninth leaves the area
    with pytest.raises(ValueError, match="leaves the area"):
        demo_uniforms(sc, bad)


def test_guided_run_without_demonstrations_is_the_ordinary_run_and_with_them_differs() -> None:
    from mav_sat.learning.guided import guided_run
    from mav_sat.learning.methods import configs_for
    from mav_sat.learning.training import Trainer

    sc = N4_M4.scenario()
    cfg, coder = configs_for("scaled", sc, seed=3, episodes=200, chunk_episodes=100, eval_every=200,
                             eval_episodes=5)
    plain = Trainer(sc, cfg, coder).run()
    none = guided_run(Trainer(sc, cfg, coder), demo_fraction=0.0, demo_until=10**9)
    np.testing.assert_array_equal(none.weights, plain.weights)
    guided = guided_run(Trainer(sc, cfg, coder), demo_fraction=0.5, demo_until=100, demo_particles=50)
    assert guided.episodes_done == 200 and not np.array_equal(guided.weights, plain.weights)
    with pytest.raises(ValueError, match="demo_fraction"):
        guided_run(Trainer(sc, cfg, coder), demo_fraction=1.5, demo_until=10)


def test_the_beyond_tasks_code_version_covers_the_reference_team_and_the_guided_driver(monkeypatch) -> None:
    from mav_sat.experiments.harness.sweep import codeversion

    name = "reference heuristic (hand-written, not learned)"
    before = ablation.beyond_tasks([name], ["n4_m4"], [1])[1].code_version
    real = codeversion.source_hash
    monkeypatch.setattr(codeversion, "source_hash",
                        lambda files: "changed" if any(f.name == "heuristic.py" for f in files) else real(files))
    assert ablation.beyond_tasks([name], ["n4_m4"], [1])[1].code_version != before
