"""The compiled kernels' arguments, built in one place from the configuration.

numba wants plain arrays and scalars, so ``mav_sat.learning.qlearning.train_chunk`` and
``greedy_episodes`` take about twenty positional values (hyper-parameters, the scenario's
geometry, the tile coder's tables). :func:`kernel_args` reads them from
``(scenario, coder, config)`` into a :class:`KernelArgs`: the hyper-parameters (``train_chunk``
only) and the scene (both kernels), each a named tuple in the kernels' positional order;
:func:`scene_args` gives the scene alone, for flying a policy (which has no training config)::

    a = kernel_args(sc, coder, cfg)
    qlearning.train_chunk(w, traj, rand, ep0, *a.train, out_f)
    qlearning.greedy_episodes(w, traj, *a.greedy, out_f, out_pos, out_act, out_det)
    qlearning.greedy_episodes(w, traj, *scene_args(sc, coder, policy.empty_distance_m), ...)

Only the per-call arrays (weights, trajectories, uniforms, outputs) and the episode offset
``ep0`` stay at the call site. The values are the configuration's own (``float``/``bool``/
``int`` casts only fix their numba types), so results are bit-identical to packing them by hand.

numpy only: no numba import here, so the arguments can be built (and tested) anywhere.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoder

if TYPE_CHECKING:  # training imports this module; the config is only read here
    from mav_sat.learning.training import TrainConfig


class HyperArgs(NamedTuple):
    """``train_chunk``'s hyper-parameters, in its positional order (after ``ep0``).

    Attributes:
        alpha0: Initial step size per update, shared over the active tiles.
        alpha_decay: Per-episode decay of the step size.
        epsilon0: Initial exploration probability.
        epsilon_decay: Per-episode decay of epsilon.
        gamma: Discount factor.
        reward_d: True for the difference reward D, False for the global reward G.
        shaping_per_m: Potential-based shaping weight (reward per metre; 0 = the paper).
    """

    alpha0: float
    alpha_decay: float
    epsilon0: float
    epsilon_decay: float
    gamma: float
    reward_d: bool
    shaping_per_m: float


class SceneArgs(NamedTuple):
    """The scenario's geometry, the state encoding and the tile coder's tables, in the positional
    order both kernels share (``train_chunk`` after the hyper-parameters, ``greedy_episodes``
    after ``traj``).

    Attributes:
        share_detections: Whether every agent sees every detected target (the team's state).
        detection_radius_m: ``R0`` (m).
        area_x_m: Area width along x (m).
        area_y_m: Area height along y (m).
        start_x_m: Agents' start x, area frame (m).
        start_y_m: Agents' start y, area frame (m).
        action_deltas_m: ``(A, 2)`` move of each action, area frame (m).
        empty_distance_m: Mean-distance feature of an empty quadrant (m).
        inv_width: Tile coder: ``(n_features,)`` inverse tile widths.
        thresholds: Tile coder: ``(n_features, n_tilings)`` ``1 - offset``, in tile widths.
        mult: Tile coder: ``(n_features,)`` uint64 hash multipliers.
        salt: Tile coder: ``(n_tilings,)`` uint64 hash salts.
        bits: Tile coder: rows per tiling are ``2**bits``.
    """

    share_detections: bool
    detection_radius_m: float
    area_x_m: float
    area_y_m: float
    start_x_m: float
    start_y_m: float
    action_deltas_m: np.ndarray
    empty_distance_m: float
    inv_width: np.ndarray
    thresholds: np.ndarray
    mult: np.ndarray
    salt: np.ndarray
    bits: int


#: ``train_chunk``'s arguments between ``ep0`` and ``out_f``: ``(*HyperArgs, *SceneArgs)``.
TrainArgs = tuple[float, float, float, float, float, bool, float,
                  bool, float, float, float, float, float, np.ndarray, float,
                  np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]


class KernelArgs(NamedTuple):
    """Both parts. Unpack :attr:`train` or :attr:`greedy` with ``*``: they are fixed-length
    tuples, so mypy checks every position against the kernel's signature."""

    hyper: HyperArgs
    scene: SceneArgs

    @property
    def train(self) -> TrainArgs:
        """``train_chunk(w, traj, rand, ep0, *train, out_f)``."""
        return (*self.hyper, *self.scene)

    @property
    def greedy(self) -> SceneArgs:
        """``greedy_episodes(w, traj, *greedy, out_f, out_pos, out_act, out_det)``."""
        return self.scene


def scene_args(scenario: Scenario, coder: TileCoder, empty_distance_m: float) -> SceneArgs:
    """The arguments both kernels share: ``scenario``'s geometry, the state encoding
    (``empty_distance_m``, a policy's or a training config's) and ``coder``'s tables.

    A policy is flown with ``greedy_episodes(w, traj, *scene_args(sc, coder, empty), ...)``.
    """
    sc, c = scenario, coder
    return SceneArgs(
        share_detections=bool(sc.share_detections), detection_radius_m=float(sc.detection_radius_m),
        area_x_m=float(sc.area_x_m), area_y_m=float(sc.area_y_m),
        start_x_m=float(sc.agent_start_m[0]), start_y_m=float(sc.agent_start_m[1]),
        action_deltas_m=sc.action_deltas_m, empty_distance_m=float(empty_distance_m),
        inv_width=c.inv_width, thresholds=c.thresholds, mult=c.mult, salt=c.salt, bits=int(c.config.bits))


def kernel_args(scenario: Scenario, coder: TileCoder, config: TrainConfig) -> KernelArgs:
    """The kernels' arguments for ``scenario``, ``coder`` and the training ``config``: its
    hyper-parameters (``train_chunk`` only) and :func:`scene_args` with its ``empty_distance_m``."""
    hyper = HyperArgs(
        alpha0=float(config.alpha0), alpha_decay=float(config.alpha_decay), epsilon0=float(config.epsilon0),
        epsilon_decay=float(config.epsilon_decay), gamma=float(config.gamma), reward_d=config.reward == "D",
        shaping_per_m=float(config.shaping_per_m))
    return KernelArgs(hyper, scene_args(scenario, coder, config.empty_distance_m))
