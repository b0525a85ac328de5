"""Learning methods (issue 15): the paper stays the default, ``scaled`` changes training only,
its policy file names the method and flies through the onboard decision path unchanged."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.methods import DEVIATIONS, PAPER_DECAY, PAPER_EPISODES, configs_for
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoderConfig
from mav_sat.learning.training import TrainConfig, Trainer
from mav_sat.onboard.controller.decision import DecisionMaker
from mav_sat.onboard.geofence import Geofence
from mav_sat.policy import PolicyError, load_policy, save_policy

pytest.importorskip("numba", reason="training needs numba (the train extra)")


def test_paper_is_the_default_method_and_unchanged():
    cfg, coder = configs_for("paper", Scenario(), seed=3)
    assert cfg == TrainConfig(seed=3) and coder == TileCoderConfig()
    assert cfg.method == "paper" and cfg.shaping_per_m == 0.0


def test_scaled_widens_tiles_with_the_area_and_stretches_the_decays_of_another_budget():
    sc = Scenario(n_agents=8, n_targets=4, area_x_m=100.0, area_y_m=100.0, agent_start_m=(50.0, 50.0),
                  horizon_steps=60, target_entry="all_sides")
    cfg, coder = configs_for("scaled", sc, seed=1)
    assert coder.length_width_m == 50.0 and coder.bits == TileCoderConfig().bits
    assert cfg.method == "scaled" and cfg.shaping_per_m > 0
    assert cfg.episodes == PAPER_EPISODES and cfg.alpha_decay == pytest.approx(PAPER_DECAY, rel=1e-12)
    # another budget: the schedules end where the paper's end after its 100,000 episodes
    long, _ = configs_for("scaled", sc, episodes=300_000)
    assert long.alpha_decay ** long.episodes == pytest.approx(PAPER_DECAY ** PAPER_EPISODES, rel=1e-6)
    assert long.epsilon_decay ** long.episodes == pytest.approx(PAPER_DECAY ** PAPER_EPISODES, rel=1e-6)
    assert long.alpha_decay > cfg.alpha_decay


def test_unknown_method_is_refused_by_name():
    with pytest.raises(ValueError, match="unknown learning method 'nope'"):
        configs_for("nope", Scenario())
    with pytest.raises(ValueError, match="shaping_per_m"):
        TrainConfig(shaping_per_m=-1.0)


def _train(sc: Scenario, cfg: TrainConfig, coder: TileCoderConfig):
    trainer = Trainer(sc, cfg, coder)
    return trainer, trainer.run()


def test_shaping_changes_training_and_zero_shaping_is_the_paper():
    sc = Scenario(n_agents=2, n_targets=3, target_entry="all_sides")
    base = dict(episodes=60, chunk_episodes=30, eval_every=60, eval_episodes=5, seed=4)
    _, paper = _train(sc, TrainConfig(**base), TileCoderConfig())
    _, zero = _train(sc, TrainConfig(**base, shaping_per_m=0.0, method="scaled"), TileCoderConfig())
    _, shaped = _train(sc, TrainConfig(**base, shaping_per_m=0.05), TileCoderConfig())
    np.testing.assert_array_equal(paper.weights, zero.weights)
    assert not np.array_equal(paper.weights, shaped.weights)


def test_scaled_policy_round_trips_and_flies_through_the_decision_path(tmp_path):
    sc = Scenario(n_agents=3, n_targets=4, area_x_m=100.0, area_y_m=100.0, agent_start_m=(50.0, 50.0),
                  horizon_steps=40, target_entry="all_sides")
    cfg, coder = configs_for("scaled", sc, episodes=40, seed=2, chunk_episodes=20, eval_every=40,
                             eval_episodes=5)
    trainer, st = _train(sc, cfg, coder)
    path = tmp_path / "scaled.npz"
    save_policy(trainer.policy(st), path)
    pol = load_policy(path)
    assert pol.extra["method"] == {"name": "scaled", "deviation": DEVIATIONS["scaled"]}
    assert pol.train_config["method"] == "scaled" and pol.train_config["shaping_per_m"] == cfg.shaping_per_m
    assert pol.coder_config.length_width_m == 50.0
    np.testing.assert_array_equal(pol.weights, st.weights)
    # the onboard decision equals the learning side's greedy action on real episode states
    traj = sample_episodes(sc, 3, 9).trajectories(sc)
    fence = Geofence.from_scenario(sc, 2.0, 30.0)
    rng = np.random.default_rng(0)
    for e in range(3):
        agents = rng.uniform(10.0, 90.0, (3, 2)).round()
        targets = traj[e, 5]  # near the sides: no two merged by the decision path
        for j in range(3):
            dm = DecisionMaker(pol, j, fence, 10.0)
            d = dm.decide(agents[j], np.delete(agents, j, axis=0), targets)
            assert d.action == pol.act(j, agents, targets, np.ones(len(targets), bool))


@pytest.mark.parametrize("name", ["n4_m4", "n8_m4", "n16_m8", "n8_m4_area100"])
def test_shipped_beyond_policies_name_their_method_and_fly_through_the_decision_path(name):
    pol = load_policy(Path(__file__).resolve().parent.parent / "policies" / "beyond" / f"{name}.npz")
    assert pol.extra["method"] == {"name": "scaled", "deviation": DEVIATIONS["scaled"]}
    assert pol.train_config["method"] == "scaled" and pol.train_config["shaping_per_m"] > 0
    sc = pol.scenario
    assert pol.coder_config.length_width_m == 25.0 * sc.area_x_m / 50.0
    fence = Geofence.from_scenario(sc, 2.0, 30.0)
    rng = np.random.default_rng(5)
    n, m = sc.n_agents, sc.n_targets
    agents = rng.integers(5, int(sc.area_x_m) - 5, (n, 2)).astype(float)
    targets = np.array([[sc.area_x_m * (i + 1) / (m + 1), sc.area_y_m / 3.0] for i in range(m)])
    actions = []
    for j in range(n):
        d = DecisionMaker(pol, j, fence, 10.0).decide(agents[j], np.delete(agents, j, axis=0), targets)
        assert d.action == pol.act(j, agents, targets, np.ones(m, bool))
        actions.append(d.action)
    assert len(set(actions)) > 1, "every agent chose the same action: the check would prove little"


def test_train_cli_method_scaled_writes_a_scaled_policy(tmp_path):
    from mav_sat.cli import main

    out = tmp_path / "s.npz"
    assert main(["train", "--agents", "2", "--targets", "4", "--target-entry", "all_sides", "--area-x-m", "100",
                 "--area-y-m", "100", "--method", "scaled", "--episodes", "60", "--chunk-episodes", "30",
                 "--eval-every", "60", "--eval-final", "5", "--no-progress", "--out", str(out)]) == 0
    pol = load_policy(out)
    assert pol.extra["method"]["name"] == "scaled" and pol.coder_config.length_width_m == 50.0
    assert pol.train_config["episodes"] == 60 and pol.train_config["shaping_per_m"] > 0


BEYOND = Path(__file__).resolve().parent.parent / "policies" / "beyond"


def test_a_controller_flies_a_policy_of_its_own_scenario_and_refuses_another_team():
    from mav_sat.commands.fly import load_checked_policy
    from mav_sat.onboard.controller.config import ControllerConfig

    # targets from all sides, M = 4: the policy's own scenario, not the paper's, is what it flies
    pol = load_checked_policy(ControllerConfig(policy=str(BEYOND / "n8_m4.npz"), vehicles=8, targets=4))
    assert pol.scenario.target_entry == "all_sides" and pol.n_agents == 8
    assert load_checked_policy(ControllerConfig(policy=str(BEYOND / "n8_m4.npz"), vehicles=8)).n_agents == 8
    with pytest.raises(PolicyError, match="another scenario.*n_agents: 8 != 4"):
        load_checked_policy(ControllerConfig(policy=str(BEYOND / "n8_m4.npz"), vehicles=4))
    with pytest.raises(PolicyError, match="another scenario.*n_targets: 4 != 2"):
        load_checked_policy(ControllerConfig(policy=str(BEYOND / "n8_m4.npz"), vehicles=8, targets=2))


def test_the_mission_tells_the_sitl_the_policys_scenario():
    from mav_sat.experiments.harness.mission.fake import sitl_scenario_argv

    assert sitl_scenario_argv(Scenario()) == []
    # targets from all sides need no option: the episodes file holds the targets
    assert sitl_scenario_argv(load_policy(BEYOND / "n8_m4.npz").scenario) == []
    area = load_policy(BEYOND / "n8_m4_area100.npz").scenario
    assert sitl_scenario_argv(area) == ["--area-x-m=100.0", "--area-y-m=100.0", "--horizon-steps=60"]


@pytest.mark.slow
@pytest.mark.integration
@pytest.mark.timeout(600)
def test_a_beyond_policy_flies_a_mission_on_the_fake(tmp_path):
    from mav_sat.experiments.harness.mission import MissionConfig, run_mission
    from mav_sat.sitl.testing import port_block

    res = run_mission(MissionConfig(vehicles=4, policy=str(BEYOND / "n4_m4.npz"), episodes=1, seed=7, speedup=5.0,
                                    port_base=port_block().offboard_base, workdir=str(tmp_path)))
    assert res["episodes_flown"] == 1 and res["sitl_mean_f"] is not None
    assert all(c is not None and c["steps_flown"] == 30 for c in res["controllers"])
    assert res["outside_area_samples"] == 0 and res["handler_exceptions"] == 0
