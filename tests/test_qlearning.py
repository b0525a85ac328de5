"""The compiled kernel equals the plain reference: same weights, same actions, same F."""

from __future__ import annotations

import inspect

import numpy as np
import pytest

from mav_sat.learning import qlearning as ql
from mav_sat.learning import qlearning_reference as ref
from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.kernel_args import HyperArgs, SceneArgs, kernel_args, scene_args
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoder, TileCoderConfig
from mav_sat.learning.training import TrainConfig


@pytest.mark.parametrize(("n", "m", "reward", "share", "empty", "shaping", "step_width"),
                         [(2, 2, "D", True, 0.0, 0.0, 0.0), (4, 2, "G", True, 0.0, 0.0, 0.0),
                          (3, 3, "D", False, -5.0, 0.0, 0.0), (4, 2, "D", True, 70.0, 0.0, 0.0),
                          (3, 4, "D", True, 0.0, 0.05, 0.0), (3, 4, "D", True, 0.0, 0.05, 10.0),
                          (2, 2, "G", False, 0.0, 0.0, 3.0)])
def test_kernel_equals_reference_weights_and_scores(n, m, reward, share, empty, shaping, step_width):
    sc = Scenario(n_agents=n, n_targets=m, share_detections=share,
                  target_entry="all_sides" if m > 2 else "west_east")
    coder = TileCoder.build(TileCoderConfig(bits=5, step_width=step_width))
    assert coder.inv_width.shape == (19 if step_width else 18,)
    rng = np.random.default_rng(n * 10 + m)
    e = 12
    traj = sample_episodes(sc, e, rng).trajectories(sc)
    rand = rng.random((e, sc.horizon_steps, n, 2))
    w_kernel = np.full((n, coder.config.n_rows, sc.n_actions), 0.01, np.float32)
    w_ref = w_kernel.copy()
    f_kernel = np.empty(e)
    hyper = (0.5, 0.999, 0.4, 0.999, 0.9)
    cfg = TrainConfig(reward=reward, alpha0=hyper[0], alpha_decay=hyper[1], epsilon0=hyper[2],
                      epsilon_decay=hyper[3], gamma=hyper[4], empty_distance_m=empty,
                      shaping_per_m=shaping)
    args = kernel_args(sc, coder, cfg)
    ql.train_chunk(w_kernel, traj, rand, 7, *args.train, f_kernel)
    f_ref = ref.train_reference(sc, coder, w_ref, traj, rand, 7, *hyper, reward, empty, shaping)
    assert np.any(w_kernel != 0.01), "training changed nothing: the test would prove nothing"
    np.testing.assert_array_equal(w_kernel, w_ref)
    np.testing.assert_array_equal(f_kernel, f_ref)

    f_g = np.empty(e)
    pos = np.empty((e, sc.horizon_steps + 1, n, 2))
    act = np.empty((e, sc.horizon_steps, n), np.int64)
    det = np.empty((e, sc.horizon_steps + 1, n, m), np.bool_)
    ql.greedy_episodes(w_kernel, traj, *args.greedy, f_g, pos, act, det)
    f_gr, act_r = ref.greedy_reference(sc, coder, w_kernel, traj, empty)
    np.testing.assert_array_equal(act, act_r)
    np.testing.assert_array_equal(f_g, f_gr)
    # recorded positions follow the recorded actions and stay inside the area
    np.testing.assert_array_equal(pos[:, 1:] - pos[:, :-1], sc.action_deltas_m[act])
    assert pos.min() >= 0 and pos.max() <= 50


def test_greedy_ties_go_to_the_lowest_index_and_masks_hold():
    sc = Scenario(n_agents=1)
    legal = np.ones(9, bool)
    legal[:3] = False
    q = np.array([5, 5, 5, 1, 2, 2, 0, 0, 0], float)
    assert ql.greedy_action_k(q, legal) == 4
    # exploration picks only legal actions, uniformly by u1
    picks = {ql.select_action_k(q, legal, 6, 1.0, 0.0, u) for u in np.linspace(0, 0.999, 60)}
    assert picks == {3, 4, 5, 6, 7, 8}
    # exploitation breaks the tie between 4 and 5 by u1
    assert {ql.select_action_k(q, legal, 6, 0.0, 0.5, u) for u in (0.1, 0.9)} == {4, 5}
    assert sc.n_actions == 9


def test_legal_mask_at_corner():
    sc = Scenario()
    legal = np.zeros(9, bool)
    n = ql.legal_mask_k(0.0, 50.0, sc.action_deltas_m, 50.0, 50.0, legal)
    assert legal.tolist() == [True, True, True, False, False, False, False, True, True] and n == 5


# kernel parameter name -> field of HyperArgs / SceneArgs (the kernel's names are short)
KERNEL_NAMES = {"alpha0": "alpha0", "alpha_decay": "alpha_decay", "eps0": "epsilon0", "eps_decay": "epsilon_decay",
                "gamma": "gamma", "reward_d": "reward_d",
                "shaping_per_m": "shaping_per_m", "share": "share_detections", "r0": "detection_radius_m",
                "area_x": "area_x_m", "area_y": "area_y_m", "start_x": "start_x_m", "start_y": "start_y_m",
                "deltas": "action_deltas_m", "empty_dist": "empty_distance_m", "inv_width": "inv_width",
                "thr": "thresholds", "mult": "mult", "salt": "salt", "bits": "bits"}


def test_kernel_args_follow_the_kernels_signatures():
    train = list(inspect.signature(ql._train_chunk).parameters)
    greedy = list(inspect.signature(ql._greedy_episodes).parameters)
    assert train[:4] == ["w", "traj", "rand", "ep0"] and train[-1] == "out_f"
    assert greedy[:2] == ["w", "traj"] and greedy[-4:] == ["out_f", "out_pos", "out_act", "out_det"]
    assert [KERNEL_NAMES[p] for p in train[4:-1]] == [*HyperArgs._fields, *SceneArgs._fields]
    assert [KERNEL_NAMES[p] for p in greedy[2:-4]] == list(SceneArgs._fields)


def test_kernel_args_come_from_the_configuration():
    sc = Scenario(n_agents=3, area_x_m=60.0, agent_start_m=(10.0, 20.0), detection_radius_m=4.0,
                  share_detections=False)
    coder = TileCoder.build(TileCoderConfig(bits=6))
    cfg = TrainConfig(reward="G", alpha0=0.5, alpha_decay=0.9, epsilon0=0.1, epsilon_decay=0.8, gamma=0.7,
                      empty_distance_m=-3.0, shaping_per_m=0.25)
    hyper, scene = kernel_args(sc, coder, cfg)
    assert hyper == (0.5, 0.9, 0.1, 0.8, 0.7, False, 0.25)
    assert (scene.share_detections, scene.detection_radius_m, scene.area_x_m, scene.area_y_m, scene.start_x_m,
            scene.start_y_m, scene.empty_distance_m, scene.bits) == (False, 4.0, 60.0, 50.0, 10.0, 20.0, -3.0, 6)
    np.testing.assert_array_equal(scene.action_deltas_m, sc.action_deltas_m)
    for name in ("inv_width", "thresholds", "mult", "salt"):
        assert getattr(scene, name) is getattr(coder, name)
    assert kernel_args(sc, coder, TrainConfig(reward="D")).hyper.reward_d
    flown = scene_args(sc, coder, -3.0)  # a policy's encoding, no training config
    assert all(np.array_equal(a, b) for a, b in zip(kernel_args(sc, coder, cfg).greedy, flown, strict=True))
