"""The search-and-track engine: ``B`` episodes of one scenario stepped together with numpy.

:class:`SearchTrackSim` holds positions ``(B, N, 2)``, target trajectories ``(B, T + 1, M, 2)``,
legal-action masks ``(B, N, A)`` and observations ``(B, N, 18)``. It needs numpy and the shared
definitions only, so batched evaluation runs without PettingZoo; ``mav_sat.learning.env`` is
the thin PettingZoo adapter over it and ``mav_sat.learning.render`` draws its state.

Step semantics (identical to ``mav_sat.learning.qlearning.greedy_episodes`` / ``train_chunk`` and
their plain reference ``mav_sat.learning.qlearning_reference``), area frame, metres:

1. ``t = 0``: every agent at ``scenario.agent_start_m``; targets at trajectory step 0;
   detections ``det_0`` with :func:`~mav_sat.learning.rewards.detection_matrix`; the observation is
   :func:`~mav_sat.learning.features.team_features` with ``known = known_targets(det_0, share)``.
2. At each ``t = 1 .. T`` every agent picks an action; a move that would leave
   ``[0, area_x_m] x [0, area_y_m]`` is illegal (masked; rejected if taken); all agents move
   ``a_j += action_deltas_m[action_j]``; targets are at trajectory step ``t``; detections
   ``det_t``; rewards ``G`` or ``D`` by :func:`~mav_sat.learning.rewards.agent_rewards`;
   ``F += G_t`` (:func:`~mav_sat.learning.rewards.global_reward`); the observation is the features
   at step ``t``.
3. The episode ends after ``T`` steps by truncation (there is no terminal state).

The engine's features are a vectorised form of ``mav_sat.learning.features.agent_features`` that adds
in the same order, so they are bit-identical to it (tests hold them equal); the greedy policy
flown through either layer scores exactly the kernel's F.

Imports numpy and ``mav_sat.learning`` modules only. Must never import MAVLink code.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from mav_sat.learning.episodes import Episodes, check_against_scenario
from mav_sat.learning.features import DEFAULT_EMPTY_DISTANCE_M, N_FEATURES
from mav_sat.learning.rewards import REWARDS, Reward, agent_rewards, detection_matrix, global_reward
from mav_sat.learning.scenario import Scenario


def agent_name(j: int) -> str:
    """PettingZoo id of agent ``j``: ``uav_j``."""
    return f"uav_{j}"


def _check_reward(reward: str) -> None:
    if reward not in REWARDS:
        raise ValueError(f"reward must be one of {REWARDS} (global G or difference D), got {reward!r}")


# -- engine ------------------------------------------------------------------------------
def batch_features(
    agents_m: np.ndarray, targets_m: np.ndarray, known: np.ndarray,
    empty_distance_m: float = DEFAULT_EMPTY_DISTANCE_M,
) -> np.ndarray:
    """Features of every agent in every episode, ``(B, N, 18)`` float64.

    Same definition as :func:`mav_sat.learning.features.team_features` (own position, then per
    quadrant ``q = (dx < 0) + 2 (dy < 0)``: known targets' count and mean distance, other
    agents' count and mean distance), for agents ``(B, N, 2)``, targets ``(B, M, 2)`` and
    ``known (B, N, M)`` bool. Sums run over targets (then agents) in index order, adding
    ``0.0`` where a point does not count, so the numbers are bit-identical to the loop form.
    """
    agents = np.asarray(agents_m, dtype=np.float64)
    targets = np.asarray(targets_m, dtype=np.float64)
    kn = np.asarray(known, dtype=np.bool_)
    b, n, _ = agents.shape
    out = np.zeros((b, n, N_FEATURES))
    out[..., 0:2] = agents
    ax, ay = agents[..., 0], agents[..., 1]
    quads = np.arange(4)
    # feature 2 + 4q: n targets, 3 + 4q: their distance sum; 4 + 4q, 5 + 4q: other agents
    for i in range(targets.shape[1]):
        dx = targets[:, i, 0][:, None] - ax
        dy = targets[:, i, 1][:, None] - ay
        q = (dx < 0.0).astype(np.int64) + 2 * (dy < 0.0).astype(np.int64)
        sel = (q[..., None] == quads) & kn[..., i, None]  # (B, N, 4)
        out[..., 2::4] += sel
        out[..., 3::4] += np.where(sel, np.sqrt(dx * dx + dy * dy)[..., None], 0.0)
    not_self = ~np.eye(n, dtype=np.bool_)
    for k in range(n):
        dx = agents[:, k, 0][:, None] - ax
        dy = agents[:, k, 1][:, None] - ay
        q = (dx < 0.0).astype(np.int64) + 2 * (dy < 0.0).astype(np.int64)
        sel = (q[..., None] == quads) & not_self[k][None, :, None]
        out[..., 4::4] += sel
        out[..., 5::4] += np.where(sel, np.sqrt(dx * dx + dy * dy)[..., None], 0.0)
    for c in (2, 4):
        cnt = out[..., c::4]
        out[..., c + 1::4] = np.where(cnt > 0.0, out[..., c + 1::4] / np.maximum(cnt, 1.0),
                                      empty_distance_m)
    return out


class SearchTrackSim:
    """``B`` episodes of the scenario stepped together (the engine; numpy only).

    Attributes (valid after :meth:`reset`):
        t: Current step, ``0 .. T`` (the same for every episode of the batch).
        pos_m: ``(B, N, 2)`` agent positions, area frame (m).
        traj_m: ``(B, T + 1, M, 2)`` target positions at every step (m).
        det: ``(B, N, M)`` detections at step ``t`` (``det[b, j, i]``: agent ``j`` within R0
            of target ``i``).
        f: ``(B,)`` objective so far, ``F = sum_{s=1..t} G_s`` (int64).
        g: ``(B,)`` targets detected at step ``t`` (int64).
    """

    def __init__(self, scenario: Scenario, reward: Reward = "D",
                 empty_distance_m: float = DEFAULT_EMPTY_DISTANCE_M) -> None:
        if not isinstance(scenario, Scenario):
            raise TypeError(f"scenario must be a mav_sat.learning.scenario.Scenario, got {type(scenario).__name__}")
        _check_reward(reward)
        if not math.isfinite(empty_distance_m):
            raise ValueError(f"empty_distance_m must be finite, got {empty_distance_m!r}")
        self.scenario = scenario
        self.reward = reward
        self.empty_distance_m = float(empty_distance_m)
        self.deltas_m = scenario.action_deltas_m
        self.n_agents = scenario.n_agents
        self.n_targets = scenario.n_targets
        self.n_actions = scenario.n_actions
        self.horizon = scenario.horizon_steps
        self._start_m = np.asarray(scenario.agent_start_m, dtype=np.float64)
        self.t = 0
        self.pos_m = np.empty((0, self.n_agents, 2))
        self.traj_m = np.empty((0, self.horizon + 1, self.n_targets, 2))
        self.det = np.zeros((0, self.n_agents, self.n_targets), dtype=np.bool_)
        self.f = np.zeros(0, dtype=np.int64)
        self.g = np.zeros(0, dtype=np.int64)
        self._ready = False

    @property
    def batch_size(self) -> int:
        return int(self.pos_m.shape[0])

    @property
    def done(self) -> bool:
        """True once ``T`` steps have been taken (every episode is truncated together)."""
        return self._ready and self.t >= self.horizon

    @property
    def targets_m(self) -> np.ndarray:
        """``(B, M, 2)`` target positions at the current step (m)."""
        return self.traj_m[:, self.t]

    def reset(self, episodes: Episodes) -> np.ndarray:
        """Start ``len(episodes)`` episodes at ``t = 0``; return their observations ``(B, N, 18)``."""
        if not isinstance(episodes, Episodes):
            raise TypeError(f"episodes must be mav_sat.learning.episodes.Episodes, got {type(episodes).__name__}; "
                            "build them with sample_episodes(scenario, n, seed)")
        if len(episodes) < 1:
            raise ValueError("reset needs at least one episode; got an empty Episodes batch")
        check_against_scenario(episodes, self.scenario)
        self.traj_m = episodes.trajectories(self.scenario)
        b = len(episodes)
        self.pos_m = np.tile(self._start_m, (b, self.n_agents, 1))
        self.t = 0
        self.det = detection_matrix(self.pos_m, self.traj_m[:, 0], self.scenario.detection_radius_m)
        self.f = np.zeros(b, dtype=np.int64)
        self.g = global_reward(self.det).astype(np.int64)
        self._ready = True
        return self.observations()

    def legal_masks(self) -> np.ndarray:
        """``(B, N, A)`` bool: the actions that keep each agent inside the area."""
        new = self.pos_m[..., None, :] + self.deltas_m  # (B, N, A, 2)
        sc = self.scenario
        return ((new[..., 0] >= 0.0) & (new[..., 0] <= sc.area_x_m)
                & (new[..., 1] >= 0.0) & (new[..., 1] <= sc.area_y_m))

    def known(self) -> np.ndarray:
        """``(B, N, M)`` bool: targets each agent knows (``mav_sat.learning.features.known_targets``)."""
        if self.scenario.share_detections:
            return np.broadcast_to(np.any(self.det, axis=-2, keepdims=True), self.det.shape).copy()
        return self.det.copy()

    def observations(self) -> np.ndarray:
        """``(B, N, 18)`` float64 features at the current step."""
        self._need_reset()
        return batch_features(self.pos_m, self.targets_m, self.known(), self.empty_distance_m)

    def illegal(self, actions: np.ndarray) -> list[tuple[int, int]]:
        """``(episode, agent)`` pairs whose action in ``actions (B, N)`` would leave the area."""
        legal = np.take_along_axis(self.legal_masks(), actions[..., None], axis=-1)[..., 0]
        return [(int(b), int(j)) for b, j in zip(*np.nonzero(~legal), strict=True)]

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
        """Advance every episode by one step.

        Args:
            actions: ``(B, N)`` integer action indices (``scenario.action_names`` order).

        Returns:
            ``(rewards (B, N) float64, detections (B, N, M) bool, done)``; ``rewards`` are
            G or D (``self.reward``) at the new step, ``done`` is True after step ``T``.

        Raises:
            ValueError: wrong shape, an index outside ``[0, A)``, or an illegal move (named by
                episode, agent, action and position).
            RuntimeError: before :meth:`reset` or after the episode is over.
        """
        self._need_reset()
        if self.done:
            raise RuntimeError(f"step() after the last step t = T = {self.horizon}; call reset() first")
        acts = np.asarray(actions)
        want = (self.batch_size, self.n_agents)
        if acts.shape != want or not np.issubdtype(acts.dtype, np.integer):
            raise ValueError(f"actions must be an integer array of shape (B, N) = {want}, "
                             f"got dtype {acts.dtype} and shape {acts.shape}")
        acts = acts.astype(np.int64)
        bad = np.argwhere((acts < 0) | (acts >= self.n_actions))
        if len(bad):
            b, j = (int(v) for v in bad[0])
            raise ValueError(f"episode {b}, agent {agent_name(j)}: action {int(acts[b, j])} is not in "
                             f"[0, {self.n_actions}) ({', '.join(self.scenario.action_names)})")
        illegal = self.illegal(acts)
        if illegal:
            b, j = illegal[0]
            raise ValueError(f"episode {b}: {self._illegal_message(j, int(acts[b, j]), self.pos_m[b, j])}")
        self.pos_m = self.pos_m + self.deltas_m[acts]
        self.t += 1
        self.det = detection_matrix(self.pos_m, self.traj_m[:, self.t], self.scenario.detection_radius_m)
        self.g = global_reward(self.det).astype(np.int64)
        self.f = self.f + self.g
        rewards = agent_rewards(self.det, self.reward).astype(np.float64)
        return rewards, self.det.copy(), self.done

    def run(self, episodes: Episodes,
            policy: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
        """Fly ``policy(observations (B, N, 18), legal_masks (B, N, A)) -> actions (B, N)`` over
        whole episodes; return F per episode ``(B,)`` int64."""
        obs = self.reset(episodes)
        while not self.done:
            self.step(np.asarray(policy(obs, self.legal_masks())))
            obs = self.observations()
        return self.f.copy()

    def _illegal_message(self, j: int, a: int, pos: np.ndarray) -> str:
        sc = self.scenario
        return (f"agent {agent_name(j)}: action {a} ({sc.action_names[a]}) from position "
                f"({pos[0]:g}, {pos[1]:g}) m would leave the area [0, {sc.area_x_m:g}] x "
                f"[0, {sc.area_y_m:g}] m; pick an action whose action_mask entry is 1")

    def _need_reset(self) -> None:
        if not self._ready:
            raise RuntimeError("SearchTrackSim used before reset(episodes); call reset first")

