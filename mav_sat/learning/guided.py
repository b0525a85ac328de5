"""Guided exploration: Q-learning that also learns from episodes flown by the hand-written team.

Q-learning is off-policy: its update ``r + gamma max_a' Q(s', a') - Q(s, a)`` learns the greedy
policy's values whatever policy chose the actions. Here a share ``demo_fraction`` of the training
episodes of every chunk, while fewer than ``demo_until`` episodes are done, is flown by the
hand-written reference team (:mod:`mav_sat.learning.heuristic`, the paper's sensing plus a
belief over the target model) instead of by epsilon-greedy; every other episode is the ordinary
training. The update, the rewards (and shaping), the state, the tile coder and the policy are the
run's own: the executed policy is still each agent's greedy Q table, flown onboard unchanged.

The demonstrations go through the compiled kernel unchanged: its epsilon-greedy rule takes a
random legal action when ``u0 < epsilon`` (``u1`` picks which), so ``u0 = -1`` and ``u1 = (rank of
the demonstrated action among the legal ones + 1/2) / number of legal actions`` make it take the
demonstrated action (:func:`demo_uniforms`; tests hold the replay equal to the team's flight).

Never imports MAVLink code.
"""

from __future__ import annotations

import numpy as np

from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.heuristic import heuristic_flights
from mav_sat.learning.kernel_args import kernel_args
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.training import RunState, Trainer


def demo_uniforms(scenario: Scenario, actions: np.ndarray) -> np.ndarray:
    """The uniforms ``(E, T, N, 2)`` that make the training kernel take ``actions (E, T, N)``.

    Raises:
        ValueError: an action that is not legal where it would be taken.
    """
    sc = scenario
    e, horizon, n = actions.shape
    deltas = sc.action_deltas_m
    pos = np.broadcast_to(np.array(sc.agent_start_m, dtype=np.float64), (e, n, 2)).copy()
    out = np.empty((e, horizon, n, 2))
    out[..., 0] = -1.0
    for t in range(horizon):
        nxt = pos[:, :, None, :] + deltas[None, None, :, :]  # (E, N, A, 2), the kernel's sums
        legal = ((nxt[..., 0] >= 0.0) & (nxt[..., 0] <= sc.area_x_m) & (nxt[..., 1] >= 0.0)
                 & (nxt[..., 1] <= sc.area_y_m))
        a = actions[:, t, :]
        if not np.take_along_axis(legal, a[..., None], axis=-1).all():
            raise ValueError(f"a demonstrated action at step {t + 1} leaves the area")
        rank = np.take_along_axis(np.cumsum(legal, axis=-1), a[..., None], axis=-1)[..., 0] - 1
        out[:, t, :, 1] = (rank + 0.5) / legal.sum(axis=-1)
        pos = pos + deltas[a]
    return out


def guided_run(trainer: Trainer, demo_fraction: float, demo_until: int, demo_particles: int = 200) -> RunState:
    """Train ``trainer``'s run to its end with demonstrations (see the module docstring); the
    team's belief is drawn afresh for every chunk (seed: the run's seed and the chunk).

    Raises:
        ValueError: ``demo_fraction`` outside [0, 1] or a negative ``demo_until``.
    """
    if not 0.0 <= demo_fraction <= 1.0 or demo_until < 0:
        raise ValueError(f"demo_fraction must be in [0, 1] and demo_until >= 0, got {demo_fraction}, {demo_until}")
    from mav_sat.learning import qlearning

    sc, cfg = trainer.scenario, trainer.config
    args = kernel_args(sc, trainer.coder, cfg)
    st = trainer.fresh_state()
    while st.episodes_done < cfg.episodes:
        n = min(cfg.chunk_episodes, cfg.episodes - st.episodes_done)
        episodes = sample_episodes(sc, n, st.episode_rng)
        traj = episodes.trajectories(sc)
        rand = st.action_rng.random((n, sc.horizon_steps, sc.n_agents, 2))
        k = int(round(demo_fraction * n)) if st.episodes_done < demo_until else 0
        if k > 0:
            seed = cfg.seed * 1_000_003 + st.episodes_done
            _, _, act = heuristic_flights(sc, episodes[:k], n_particles=demo_particles, seed=seed)
            rand[:k] = demo_uniforms(sc, act)
        f = np.empty(n)
        qlearning.train_chunk(st.weights, traj, rand, st.episodes_done, *args.train, f)
        st.episodes_done += n
    return st
