"""Plain reference implementation of the training and evaluation loops (slow, readable).

It builds every step from the shared definitions (``mav_sat.learning.rewards`` for detections and
rewards, ``mav_sat.learning.features`` for the state, ``mav_sat.learning.tiles.tile_rows`` for the active rows)
and spells out tabular-style Q-learning with linear function approximation. The compiled
kernel in ``mav_sat.learning.qlearning`` fuses all of this into one loop; tests hold the two equal,
weight for weight and action for action, on the same episodes and uniforms. Never used for
real training (about 1000 agent-steps per second).
"""

from __future__ import annotations

import numpy as np

from mav_sat.learning.features import N_FEATURES, known_targets, team_features
from mav_sat.learning.rewards import Reward, agent_rewards, detection_matrix, global_reward
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.shaping import potential
from mav_sat.learning.tiles import TileCoder, tile_rows


def legal_actions(scenario: Scenario, pos_m: np.ndarray) -> np.ndarray:
    """Boolean mask of the actions that keep an agent at ``pos_m`` inside the area."""
    new = pos_m[None, :] + scenario.action_deltas_m
    return ((new[:, 0] >= 0.0) & (new[:, 0] <= scenario.area_x_m)
            & (new[:, 1] >= 0.0) & (new[:, 1] <= scenario.area_y_m))


def q_values(w_j: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """``Q(s, .) = sum_k w[row_k(s), .]`` in float64, added in tiling order."""
    q = np.zeros(w_j.shape[1])
    for r in rows:
        q += w_j[r]
    return q


def epsilon_greedy(q: np.ndarray, legal: np.ndarray, eps: float, u0: float, u1: float) -> int:
    candidates = np.flatnonzero(legal)
    if u0 >= eps:
        best = q[candidates].max()
        candidates = candidates[q[candidates] == best]
    return int(candidates[min(int(u1 * len(candidates)), len(candidates) - 1)])


def greedy(q: np.ndarray, legal: np.ndarray) -> int:
    """Lowest-index legal action of largest value."""
    masked = np.where(legal, q, -np.inf)
    return int(np.argmax(masked))


def _observe(scenario: Scenario, coder: TileCoder, w: np.ndarray, agents: np.ndarray,
             targets: np.ndarray, det: np.ndarray, empty_distance_m: float, t: int) -> tuple[np.ndarray, np.ndarray]:
    known = known_targets(det, scenario.share_detections)
    feats = team_features(agents, targets, known, empty_distance_m,
                          step=t if coder.config.n_features > N_FEATURES else None)
    rows = np.stack([tile_rows(coder, f) for f in feats])
    q = np.stack([q_values(w[j], rows[j]) for j in range(len(agents))])
    return rows, q


def train_reference(
    scenario: Scenario, coder: TileCoder, w: np.ndarray, traj: np.ndarray, rand: np.ndarray,
    ep0: int, alpha0: float, alpha_decay: float, eps0: float, eps_decay: float, gamma: float,
    reward: Reward, empty_distance_m: float, shaping_per_m: float = 0.0,
) -> np.ndarray:
    """Same contract as ``mav_sat.learning.qlearning.train_chunk``; returns F per episode."""
    n, n_t = scenario.n_agents, coder.config.n_tilings
    horizon = traj.shape[1] - 1
    start = np.asarray(scenario.agent_start_m, dtype=np.float64)
    f_out = np.zeros(traj.shape[0])
    for e in range(traj.shape[0]):
        alpha = alpha0 * alpha_decay ** (ep0 + e)
        eps = eps0 * eps_decay ** (ep0 + e)
        agents = np.tile(start, (n, 1))
        det = detection_matrix(agents, traj[e, 0], scenario.detection_radius_m)
        rows, q = _observe(scenario, coder, w, agents, traj[e, 0], det, empty_distance_m, 0)
        phi = potential(agents, traj[e, 0], det, shaping_per_m)
        for t in range(1, horizon + 1):
            acts = [epsilon_greedy(q[j], legal_actions(scenario, agents[j]), eps,
                                   rand[e, t - 1, j, 0], rand[e, t - 1, j, 1]) for j in range(n)]
            agents = agents + scenario.action_deltas_m[acts]
            det = detection_matrix(agents, traj[e, t], scenario.detection_radius_m)
            f_out[e] += global_reward(det)
            r = agent_rewards(det, reward).astype(np.float64)
            if shaping_per_m != 0.0:
                phi2 = potential(agents, traj[e, t], det, shaping_per_m)
                r = r + (gamma * phi2 - phi)
                phi = phi2
            rows2, q2 = _observe(scenario, coder, w, agents, traj[e, t], det, empty_distance_m, t)
            for j in range(n):
                target = float(r[j])
                if t < horizon:
                    target += gamma * q2[j][legal_actions(scenario, agents[j])].max()
                delta = target - q[j, acts[j]]
                for k in range(n_t):
                    cell = (j, rows[j, k], acts[j])
                    w[cell] = np.float32(np.float64(w[cell]) + (alpha / n_t) * delta)
                q2[j, acts[j]] = q_values(w[j], rows2[j])[acts[j]]
            rows, q = rows2, q2
    return f_out


def greedy_reference(scenario: Scenario, coder: TileCoder, w: np.ndarray, traj: np.ndarray,
                     empty_distance_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy flight on every episode: ``(F per episode, actions (E, T, N))``."""
    n = scenario.n_agents
    horizon = traj.shape[1] - 1
    start = np.asarray(scenario.agent_start_m, dtype=np.float64)
    f_out = np.zeros(traj.shape[0])
    acts_out = np.zeros((traj.shape[0], horizon, n), dtype=np.int64)
    for e in range(traj.shape[0]):
        agents = np.tile(start, (n, 1))
        det = detection_matrix(agents, traj[e, 0], scenario.detection_radius_m)
        for t in range(1, horizon + 1):
            _, q = _observe(scenario, coder, w, agents, traj[e, t - 1], det, empty_distance_m, t - 1)
            acts = [greedy(q[j], legal_actions(scenario, agents[j])) for j in range(n)]
            acts_out[e, t - 1] = acts
            agents = agents + scenario.action_deltas_m[acts]
            det = detection_matrix(agents, traj[e, t], scenario.detection_radius_m)
            f_out[e] += global_reward(det)
    return f_out, acts_out
