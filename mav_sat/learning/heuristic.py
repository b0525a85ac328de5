"""A hand-written search-and-track team with the paper's sensing: a reference, not a learned policy.

A yardstick for the learned policies at N = 4, M = 4: how close to P1 a team comes with the
sensing they have. This team sees, at every step, exactly what the onboard controller sees: its own
position, the team's positions and the positions of the targets detected at this step by some
pursuer (the shared reports, no identity). It also knows the scenario's target model (target
``i`` enters from side ``i mod 4`` at a uniform point and flies straight at its speed to a POI
uniform in the centre box), which a learner learns from its training episodes, and it keeps a
memory across steps, which the paper's (memoryless) policies do not have:

* **belief**: per target, ``n_particles`` trajectories drawn from the target model (the same
  draw for every episode, from ``seed``); after every step the particles of a target
  that is not detected are removed where some pursuer is within ``R0`` (it would have been
  detected there), so the belief holds only the trajectories the team has not yet ruled out;
* **identity**: a detected position is given to the target whose track (last position plus
  last velocity) is within 1.5 m, else to the untracked target with the most surviving
  particles within 2 m, else to the first untracked target;
* **roles**: pursuer ``j`` is responsible for target ``j mod M``: while that target is detected
  it moves to the legal cell nearest the target's predicted next position (a track); otherwise
  it searches: it takes the legal action with the largest value ``sum over surviving particles
  k of discount**(s_k - t - 1) (T + 1 - s_k)``, ``s_k`` the earliest step at which a pursuer
  moving at most 3 m per step along the axes could be within ``R0`` of particle ``k`` (plus
  1e-3 x the undiscounted sum, which steers it while nothing is near). With ``rollout`` an
  action is scored instead by the whole path this rule then flies, the belief shrinking as it
  sweeps (a one-step rollout of the rule).

The search rule's ``discount`` (0.7) and the particle count were chosen on other episodes
(seed 2024) than the ones the ablation table scores (the scaling study's, seed 12345).
Ties go to the lowest action index. The score is F, the paper's objective, on the episodes
given (the scaling study's evaluation episodes for the ablation table). numba compiles the
loop (the ``train`` extra); numpy only otherwise. Never imports MAVLink code.
"""

from __future__ import annotations

import math

import numpy as np

from mav_sat._util.jit import njit
from mav_sat.learning.episodes import Episodes, sample_episodes
from mav_sat.learning.scenario import Scenario

PARTICLE_SEED = 777
N_PARTICLES = 1000
DISCOUNT = 0.7


def _l1_to_disc(dx: float, dy: float, r: float) -> float:
    """L1 distance from a point to the disc of radius ``r`` whose centre is ``(dx, dy)`` away."""
    dx = abs(dx)
    dy = abs(dy)
    if dx * dx + dy * dy <= r * r:
        return 0.0
    h = r / math.sqrt(2.0)
    if dx >= h and dy >= h:
        return dx + dy - 2.0 * h
    if dx < h:
        return dy - math.sqrt(r * r - dx * dx)
    return dx - math.sqrt(r * r - dy * dy)


def _search_value(x: float, y: float, t1: int, ptraj: np.ndarray, alive: np.ndarray, i: int,
                  r0: float, vmax: float, discount: float) -> float:
    """Value of being at ``(x, y)`` at step ``t1`` for target ``i``'s surviving particles: each
    particle is worth its remaining steps ``T + 1 - s`` if caught at step ``s`` (the earliest a
    pursuer at ``vmax`` per step could), discounted by ``discount ** (s - t1)``; plus, to break
    ties, 1e-3 x the undiscounted sum."""
    horizon = ptraj.shape[1] - 1
    v_near = 0.0
    v_far = 0.0
    for k in range(ptraj.shape[0]):
        if not alive[i, k]:
            continue
        for s in range(t1, horizon + 1):
            need = _l1_to_disc(ptraj[k, s, i, 0] - x, ptraj[k, s, i, 1] - y, r0)
            if need <= vmax * (s - t1) + 1e-9:
                v_near += (horizon + 1 - s) * (1.0 if s == t1 else discount ** (s - t1))
                v_far += horizon + 1 - s
                break
    return v_near + 1e-3 * v_far


def _rollout(x: float, y: float, t1: int, ptraj: np.ndarray, alive: np.ndarray, work: np.ndarray, i: int,
             r0: float, vmax: float, discount: float, deltas: np.ndarray, area_x: float, area_y: float) -> float:
    """Remaining steps summed over target ``i``'s surviving particles (each caught at the first
    step the path comes within ``r0``) along the path that is at ``(x, y)`` at step ``t1`` and then
    follows the base rule (the largest :func:`_search_value`, the belief shrinking as it sweeps)."""
    horizon = ptraj.shape[1] - 1
    for k in range(ptraj.shape[0]):
        work[i, k] = alive[i, k]
    total = 0.0
    for s in range(t1, horizon + 1):
        for k in range(ptraj.shape[0]):
            if work[i, k]:
                qx = ptraj[k, s, i, 0] - x
                qy = ptraj[k, s, i, 1] - y
                if qx * qx + qy * qy <= r0 * r0:
                    work[i, k] = False
                    total += horizon + 1 - s
        if s == horizon:
            break
        best_v = -np.inf
        bx = x
        by = y
        for a in range(deltas.shape[0]):
            nx = x + deltas[a, 0]
            ny = y + deltas[a, 1]
            if nx < 0.0 or nx > area_x or ny < 0.0 or ny > area_y:
                continue
            v = _search_value(nx, ny, s + 1, ptraj, work, i, r0, vmax, discount)
            if v > best_v:
                best_v = v
                bx = nx
                by = ny
        x = bx
        y = by
    return total


def _fly(traj: np.ndarray, ptraj: np.ndarray, n: int, start_x: float, start_y: float, area_x: float,
         area_y: float, deltas: np.ndarray, r0: float, box_x: float, box_y: float, discount: float,
         rollout: bool, out_f: np.ndarray, out_first: np.ndarray, out_act: np.ndarray) -> None:
    """Fly the team on every episode of ``traj (E, T + 1, M, 2)``; F into ``out_f (E,)``, the first
    step (1..T) each target is detected into ``out_first (E, M)`` (``T + 1``: never), each pursuer's
    action at each step into ``out_act (E, T, N)``."""
    m = traj.shape[2]
    horizon = traj.shape[1] - 1
    n_p = ptraj.shape[0]
    n_a = deltas.shape[0]
    vmax = 0.0
    for a in range(n_a):
        vmax = max(vmax, abs(deltas[a, 0]) + abs(deltas[a, 1]))
    pos = np.empty((n, 2))
    alive = np.ones((m, n_p), dtype=np.bool_)
    seen = np.zeros(m, dtype=np.bool_)  # detected at the current step
    seen_prev = np.zeros(m, dtype=np.bool_)
    tpos = np.zeros((m, 2))  # last known position
    tvel = np.zeros((m, 2))
    det_pos = np.zeros((m, 2))
    taken = np.zeros(m, dtype=np.bool_)
    work = np.ones((m, n_p), dtype=np.bool_)  # the rollouts' belief
    for e in range(traj.shape[0]):
        alive[:, :] = True
        seen[:] = False
        seen_prev[:] = False
        for j in range(n):
            pos[j, 0] = start_x
            pos[j, 1] = start_y
        f_total = 0.0
        out_first[e, :] = horizon + 1
        for t in range(horizon + 1):
            # -- observe step t: the detected positions (no identity) --------------------------
            n_det = 0
            for i in range(m):
                hit = False
                for j in range(n):
                    dx = pos[j, 0] - traj[e, t, i, 0]
                    dy = pos[j, 1] - traj[e, t, i, 1]
                    if dx * dx + dy * dy <= r0 * r0:
                        hit = True
                if hit and t > 0 and out_first[e, i] > horizon:
                    out_first[e, i] = t
                if hit:
                    det_pos[n_det, 0] = traj[e, t, i, 0]
                    det_pos[n_det, 1] = traj[e, t, i, 1]
                    n_det += 1
            if t > 0:
                f_total += n_det
            if t == horizon:
                break
            seen_prev[:] = seen
            seen[:] = False
            taken[:] = False
            for d in range(n_det):  # identity: a track first, then the belief
                px = det_pos[d, 0]
                py = det_pos[d, 1]
                best = -1
                for i in range(m):
                    if seen_prev[i] and not taken[i]:
                        qx = tpos[i, 0] + tvel[i, 0] - px
                        qy = tpos[i, 1] + tvel[i, 1] - py
                        if qx * qx + qy * qy <= 1.5 * 1.5:
                            best = i
                            break
                if best < 0:
                    most = 0
                    for i in range(m):
                        if taken[i] or seen_prev[i]:
                            continue
                        c = 0
                        for k in range(n_p):
                            if alive[i, k]:
                                qx = ptraj[k, t, i, 0] - px
                                qy = ptraj[k, t, i, 1] - py
                                if qx * qx + qy * qy <= 4.0:
                                    c += 1
                        if c > most:
                            most = c
                            best = i
                if best < 0:
                    for i in range(m):
                        if not taken[i]:
                            best = i
                            break
                taken[best] = True
                seen[best] = True
                if seen_prev[best]:
                    tvel[best, 0] = px - tpos[best, 0]
                    tvel[best, 1] = py - tpos[best, 1]
                else:  # first sight: assume it heads for the centre at up to 1 m per step
                    qx = box_x - px
                    qy = box_y - py
                    dn = math.sqrt(qx * qx + qy * qy)
                    tvel[best, 0] = qx / dn if dn > 1.0 else qx
                    tvel[best, 1] = qy / dn if dn > 1.0 else qy
                tpos[best, 0] = px
                tpos[best, 1] = py
            for i in range(m):  # belief: an undetected target is not near any pursuer
                if seen[i]:
                    continue
                left = 0
                for k in range(n_p):
                    if alive[i, k]:
                        for j in range(n):
                            qx = ptraj[k, t, i, 0] - pos[j, 0]
                            qy = ptraj[k, t, i, 1] - pos[j, 1]
                            if qx * qx + qy * qy <= r0 * r0:
                                alive[i, k] = False
                                break
                        if alive[i, k]:
                            left += 1
                if left == 0:  # the belief was wrong (a mixed-up identity): start it again
                    for k in range(n_p):
                        alive[i, k] = True
            # -- decide: track the own target, or search for it --------------------------------
            for j in range(n):
                i = j % m
                best_a = 0
                best_v = -np.inf
                for a in range(n_a):
                    x = pos[j, 0] + deltas[a, 0]
                    y = pos[j, 1] + deltas[a, 1]
                    if x < 0.0 or x > area_x or y < 0.0 or y > area_y:
                        continue
                    if seen[i]:
                        qx = tpos[i, 0] + tvel[i, 0] - x
                        qy = tpos[i, 1] + tvel[i, 1] - y
                        v = -math.sqrt(qx * qx + qy * qy)
                    else:
                        v = _search_value(x, y, t + 1, ptraj, alive, i, r0, vmax, discount)
                        if rollout:  # the base rule's value of the whole path that starts with a
                            v = _rollout(x, y, t + 1, ptraj, alive, work, i, r0, vmax, discount, deltas,
                                         area_x, area_y) + 1e-6 * v
                    if v > best_v:
                        best_v = v
                        best_a = a
                out_act[e, t, j] = best_a
                pos[j, 0] += deltas[best_a, 0]
                pos[j, 1] += deltas[best_a, 1]
        out_f[e] = f_total


_l1_to_disc = njit(_l1_to_disc)
_search_value = njit(_search_value)
_rollout = njit(_rollout)
fly = njit(_fly)


def particles(scenario: Scenario, n_particles: int = N_PARTICLES, seed: int = PARTICLE_SEED) -> np.ndarray:
    """The belief's trajectories, ``(K, T + 1, M, 2)``: draws of the scenario's own target model."""
    return sample_episodes(scenario, n_particles, seed).trajectories(scenario)


def heuristic_scores(scenario: Scenario, episodes: Episodes, n_particles: int = N_PARTICLES,
                     seed: int = PARTICLE_SEED, discount: float = DISCOUNT,
                     rollout: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """F of the hand-written team on each of ``episodes``, ``(E,)``, and the first step each
    target was detected, ``(E, M)`` (``T + 1``: never). ``rollout`` scores each search action by
    the base rule's whole path instead of its one-step value (75x the CPU; it gained nothing).

    Raises:
        ValueError: fewer than one particle, or a discount outside [0, 1].
    """
    f, first, _ = heuristic_flights(scenario, episodes, n_particles, seed, discount, rollout)
    return f, first


def heuristic_flights(scenario: Scenario, episodes: Episodes, n_particles: int = N_PARTICLES,
                      seed: int = PARTICLE_SEED, discount: float = DISCOUNT,
                      rollout: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`heuristic_scores` and the team's actions, ``(E, T, N)`` (indices of the scenario's
    actions, every one legal where it was taken)."""
    if n_particles < 1 or not 0.0 <= discount <= 1.0:
        raise ValueError(f"n_particles must be >= 1 and discount in [0, 1], got {n_particles}, {discount}")
    sc = scenario
    traj = episodes.trajectories(sc)
    out = np.empty(traj.shape[0])
    first = np.empty((traj.shape[0], sc.n_targets), dtype=np.int64)
    act = np.zeros((traj.shape[0], sc.horizon_steps, sc.n_agents), dtype=np.int64)
    fly(traj, particles(sc, n_particles, seed), sc.n_agents, float(sc.agent_start_m[0]),
        float(sc.agent_start_m[1]), float(sc.area_x_m), float(sc.area_y_m), sc.action_deltas_m,
        float(sc.detection_radius_m), sc.area_x_m / 2.0, sc.area_y_m / 2.0, float(discount), bool(rollout),
        out, first, act)
    return out, first, act
