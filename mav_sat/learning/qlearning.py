"""Independent tile-coded Q-learning, the compiled kernel: one fused loop per chunk of episodes.

Each agent ``j`` has its own linear action-value function over the tile coder's rows,
``Q_j(s, a) = sum_k w_j[row_k(s), a]`` (float32 weights, summed in float64 in tiling order),
and learns from its own reward (G or D, see ``mav_sat.learning.rewards``) by Q-learning::

    delta = r_j + gamma * max_{a' legal} Q_j(s', a') - Q_j(s, a)      (no bootstrap at t = T)
    w_j[row_k(s), a] += (alpha_e / n_tilings) * delta                 for each active row k

where ``r_j`` may carry a potential-based shaping term ``gamma Phi_j(s') - Phi_j(s)``
(``shaping_per_m > 0``; :func:`mav_sat.learning.shaping.potential`, a training-only signal from the true target
positions; 0, the paper, leaves the reward as it is), with
``alpha_e = alpha0 * alpha_decay**e`` and ``epsilon_e = epsilon0 * epsilon_decay**e`` at episode ``e``.
Actions are epsilon-greedy over the legal actions (moves that stay inside the area); greedy
ties are broken uniformly at random in training and by the lowest action index in evaluation
(the inference rule, so evaluation equals flying).

Randomness is data: the caller passes, per episode, the target trajectories and two uniforms
per agent and step (``u0`` decides explore or exploit, ``u1`` picks among the candidates), so
this kernel and the plain reference (``mav_sat.learning.qlearning_reference``) consume identical
numbers and must produce identical weights. numba compiles it (the ``train`` extra).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numpy as np

from mav_sat._util.jit import HAVE_NUMBA, njit
from mav_sat.learning.features import N_FEATURES, _agent_features
from mav_sat.learning.shaping import _potential
from mav_sat.learning.tiles import tile_rows_into as tile_rows_k

F = TypeVar("F", bound=Callable[..., Any])


def _inline(fn: F) -> F:
    """``njit``, inlined into its compiled callers: no call, and no reference counting of the
    arrays passed (which costs more than the small helpers themselves)."""
    if not HAVE_NUMBA:
        return fn
    import numba

    return cast(F, numba.njit(cache=True, fastmath=False, nogil=True, inline="always")(fn))


agent_features_k = _inline(_agent_features)


def _legal_mask(x: float, y: float, deltas: np.ndarray, area_x: float, area_y: float,
                out: np.ndarray) -> int:
    n = 0
    for a in range(deltas.shape[0]):
        nx = x + deltas[a, 0]
        ny = y + deltas[a, 1]
        ok = nx >= 0.0 and nx <= area_x and ny >= 0.0 and ny <= area_y
        out[a] = ok
        if ok:
            n += 1
    return n


legal_mask_k = _inline(_legal_mask)


def _row_sums9(w: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """:func:`_q_values` for nine actions (the paper's action set).

    Plain loops; with numba, C-contiguous arrays get an explicitly vectorised version (the
    same float64 additions in the same order, four actions per instruction, no fastmath).
    """
    for a in range(9):
        out[a] = 0.0
    for k in range(rows.shape[0]):
        r = rows[k]
        for a in range(9):
            out[a] += np.float64(w[r, a])


def _q_values(w: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
    """``out[a] = sum_k float64(w[rows[k], a])``, in tiling order."""
    n_a = w.shape[1]
    if n_a == 9:
        _row_sums9(w, rows, out)
        return
    for a in range(n_a):
        out[a] = 0.0
    for k in range(rows.shape[0]):
        r = rows[k]
        for a in range(n_a):
            out[a] += np.float64(w[r, a])


def _row_sums9_block(w: np.ndarray, rows: np.ndarray, out: np.ndarray, j: int, count: int) -> None:
    """:func:`_row_sums9` of agents ``j .. j + count - 1`` (``w (N, rows, 9)``, ``rows (N, n_tilings)``,
    ``out (N, 9)``); compiled, with ``count`` a constant, their sums share one loop so that
    their independent chains of additions overlap."""
    for i in range(count):
        _row_sums9(w[j + i], rows[j + i], out[j + i])


if HAVE_NUMBA:
    from llvmlite import ir
    from numba import types
    from numba.core import cgutils
    from numba.extending import intrinsic, overload

    def _is_c(t: Any, ndim: int, dtypes: tuple[Any, ...]) -> bool:
        return isinstance(t, types.Array) and t.ndim == ndim and t.layout == "C" and t.dtype in dtypes

    def _emit_row_sums9(builder: Any, jobs: list[tuple[Any, Any, Any]], n_k: Any, n_cols: Any,
                        f32: bool) -> None:
        """For each job ``(w, rows, out)`` (pointers to one agent's weights, rows and Q-values),
        ``out[0:9] = sum_k w[rows[k], 0:9]`` as ``<4 x double>, <4 x double>, double`` adds;
        the jobs share the loop over k, so their (independent) chains of additions overlap."""
        i64 = ir.IntType(64)
        f64 = ir.DoubleType()
        v4 = ir.VectorType(f64, 4)
        v4_in = ir.VectorType(ir.FloatType() if f32 else f64, 4)
        accs = [(cgutils.alloca_once_value(builder, ir.Constant(v4, [0.0] * 4)),
                 cgutils.alloca_once_value(builder, ir.Constant(v4, [0.0] * 4)),
                 cgutils.alloca_once_value(builder, ir.Constant(f64, 0.0))) for _ in jobs]
        with cgutils.for_range(builder, n_k) as loop:
            for (w, rows, _), (acc0, acc1, acc2) in zip(jobs, accs, strict=True):
                r = builder.load(builder.gep(rows, [loop.index]))
                row = builder.gep(w, [builder.mul(r, n_cols)])
                x0 = builder.load(builder.bitcast(row, v4_in.as_pointer()), align=4)
                x1 = builder.load(builder.bitcast(builder.gep(row, [ir.Constant(i64, 4)]), v4_in.as_pointer()),
                                  align=4)
                x2 = builder.load(builder.gep(row, [ir.Constant(i64, 8)]))
                if f32:  # exact widening, as np.float64(w[r, a])
                    x0 = builder.fpext(x0, v4)
                    x1 = builder.fpext(x1, v4)
                    x2 = builder.fpext(x2, f64)
                builder.store(builder.fadd(builder.load(acc0), x0), acc0)
                builder.store(builder.fadd(builder.load(acc1), x1), acc1)
                builder.store(builder.fadd(builder.load(acc2), x2), acc2)
        for (_, _, out), (acc0, acc1, acc2) in zip(jobs, accs, strict=True):
            s0 = builder.load(acc0)
            s1 = builder.load(acc1)
            for a in range(4):
                lane = ir.Constant(ir.IntType(32), a)
                builder.store(builder.extract_element(s0, lane), builder.gep(out, [ir.Constant(i64, a)]))
                builder.store(builder.extract_element(s1, lane), builder.gep(out, [ir.Constant(i64, 4 + a)]))
            builder.store(builder.load(acc2), builder.gep(out, [ir.Constant(i64, 8)]))

    @intrinsic
    def _row_sums9_simd(typingctx: Any, w: Any, rows: Any, out: Any) -> Any:
        """One agent: ``w (rows, 9)``, ``rows (n_tilings,)``, ``out (9,)``."""
        sig = types.void(w, rows, out)
        f32 = w.dtype == types.float32

        def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
            wa, ra, oa = (context.make_array(t)(context, builder, v) for t, v in zip(sig.args, args, strict=True))
            n_cols = cgutils.unpack_tuple(builder, wa.shape, 2)[1]
            n_k = cgutils.unpack_tuple(builder, ra.shape, 1)[0]
            _emit_row_sums9(builder, [(wa.data, ra.data, oa.data)], n_k, n_cols, f32)
            return context.get_dummy_value()

        return sig, codegen

    def _row_sums9_block_simd(count: int) -> Any:
        """The intrinsic for ``count`` agents ``j, j + 1, ...`` at once."""

        @intrinsic
        def block(typingctx: Any, w: Any, rows: Any, out: Any, j: Any) -> Any:
            sig = types.void(w, rows, out, j)
            f32 = w.dtype == types.float32

            def codegen(context: Any, builder: Any, sig: Any, args: Any) -> Any:
                wa, ra, oa = (context.make_array(t)(context, builder, v)
                              for t, v in zip(sig.args[:3], args[:3], strict=True))
                j0 = context.cast(builder, args[3], sig.args[3], types.int64)
                _, n_rows, n_cols = cgutils.unpack_tuple(builder, wa.shape, 3)
                n_k = cgutils.unpack_tuple(builder, ra.shape, 2)[1]
                n_q = cgutils.unpack_tuple(builder, oa.shape, 2)[1]
                jobs = []
                for i in range(count):
                    jj = builder.add(j0, ir.Constant(ir.IntType(64), i))
                    jobs.append((builder.gep(wa.data, [builder.mul(jj, builder.mul(n_rows, n_cols))]),
                                 builder.gep(ra.data, [builder.mul(jj, n_k)]),
                                 builder.gep(oa.data, [builder.mul(jj, n_q)])))
                _emit_row_sums9(builder, jobs, n_k, n_cols, f32)
                return context.get_dummy_value()

            return sig, codegen

        return block

    _BLOCKS = {c: _row_sums9_block_simd(c) for c in (2, 4)}

    @overload(_row_sums9, inline="always")
    def _row_sums9_ov(w, rows, out):  # unannotated: numba matches the implementation's signature
        if (_is_c(w, 2, (types.float32, types.float64)) and _is_c(rows, 1, (types.int64,))
                and _is_c(out, 1, (types.float64,))):
            return lambda w, rows, out: _row_sums9_simd(w, rows, out)

        def plain(w, rows, out):  # other layouts
            for a in range(9):
                out[a] = 0.0
            for k in range(rows.shape[0]):
                r = rows[k]
                for a in range(9):
                    out[a] += np.float64(w[r, a])

        return plain


    @overload(_row_sums9_block, inline="always", prefer_literal=True)
    def _row_sums9_block_ov(w, rows, out, j, count):  # unannotated, as above
        if not isinstance(count, types.IntegerLiteral):
            return None
        c = count.literal_value
        if (c in _BLOCKS and _is_c(w, 3, (types.float32, types.float64)) and _is_c(rows, 2, (types.int64,))
                and _is_c(out, 2, (types.float64,)) and isinstance(j, types.Integer)):
            simd = _BLOCKS[c]
            return lambda w, rows, out, j, count: simd(w, rows, out, j)

        def plain(w, rows, out, j, count):  # other layouts
            for i in range(count):
                _row_sums9(w[j + i], rows[j + i], out[j + i])

        return plain


q_values_k = _inline(_q_values)


def _greedy_action(q: np.ndarray, legal: np.ndarray) -> int:
    """Lowest-index legal action with the largest value (the inference rule)."""
    best = -1
    qmax = -np.inf
    for a in range(q.shape[0]):
        if legal[a] and (best < 0 or q[a] > qmax):
            best = a
            qmax = q[a]
    return best


greedy_action_k = _inline(_greedy_action)


def _select_action(q: np.ndarray, legal: np.ndarray, n_legal: int, eps: float, u0: float,
                   u1: float) -> int:
    """Epsilon-greedy with uniform random tie-breaking, driven by the uniforms ``u0, u1``."""
    if u0 < eps:
        pick = min(int(u1 * n_legal), n_legal - 1)
        for a in range(q.shape[0]):
            if legal[a]:
                if pick == 0:
                    return a
                pick -= 1
    qmax = -np.inf
    n_ties = 0
    for a in range(q.shape[0]):
        if legal[a]:
            if q[a] > qmax:
                qmax = q[a]
                n_ties = 1
            elif q[a] == qmax:
                n_ties += 1
    pick = min(int(u1 * n_ties), n_ties - 1)
    for a in range(q.shape[0]):
        if legal[a] and q[a] == qmax:
            if pick == 0:
                return a
            pick -= 1
    return -1  # unreachable: the stay action is always legal


select_action_k = _inline(_select_action)


def _detect(pos: np.ndarray, targets: np.ndarray, r0: float, det: np.ndarray, counts: np.ndarray) -> int:
    """Fill ``det[j, i]`` (distance <= r0) and ``counts[i]`` (detectors per target); return G."""
    r2 = r0 * r0
    g = 0
    for i in range(targets.shape[0]):
        c = 0
        for j in range(pos.shape[0]):
            dx = pos[j, 0] - targets[i, 0]
            dy = pos[j, 1] - targets[i, 1]
            d = dx * dx + dy * dy <= r2
            det[j, i] = d
            if d:
                c += 1
        counts[i] = c
        if c > 0:
            g += 1
    return g


detect_k = _inline(_detect)


potential_k = _inline(_potential)


def _observe(pos: np.ndarray, targets: np.ndarray, det: np.ndarray, counts: np.ndarray, share: bool,
             empty_dist: float, inv_width: np.ndarray, thr: np.ndarray, mult: np.ndarray,
             salt: np.ndarray, bits: int, w: np.ndarray, known: np.ndarray, feat: np.ndarray,
             hbuf: np.ndarray, rows: np.ndarray, q: np.ndarray, t: float) -> None:
    """Features, active rows and Q-values of every agent at the current positions, step ``t``
    (the 19th feature when the coder has one: ``feat`` is as long as ``inv_width``)."""
    n = pos.shape[0]
    for j in range(n):
        for i in range(targets.shape[0]):
            known[i] = counts[i] > 0 if share else det[j, i]
        agent_features_k(j, pos, targets, known, empty_dist, feat)
        if feat.shape[0] > N_FEATURES:
            feat[N_FEATURES] = t
        tile_rows_k(feat, inv_width, thr, mult, salt, bits, hbuf, rows[j])
    j = 0
    if w.shape[2] == 9:  # blocks of agents: their independent sums overlap
        while j + 3 < n:
            _row_sums9_block(w, rows, q, j, 4)
            j += 4
        if j + 1 < n:
            _row_sums9_block(w, rows, q, j, 2)
            j += 2
    while j < n:
        q_values_k(w[j], rows[j], q[j])
        j += 1


observe_k = _inline(_observe)


def _train_chunk(
    w: np.ndarray, traj: np.ndarray, rand: np.ndarray, ep0: int,
    alpha0: float, alpha_decay: float, eps0: float, eps_decay: float, gamma: float,
    reward_d: bool, shaping_per_m: float, share: bool, r0: float, area_x: float, area_y: float,
    start_x: float, start_y: float, deltas: np.ndarray, empty_dist: float,
    inv_width: np.ndarray, thr: np.ndarray, mult: np.ndarray, salt: np.ndarray, bits: int,
    out_f: np.ndarray,
) -> None:
    """Train on ``traj.shape[0]`` episodes in place; ``out_f[e]`` gets each episode's F.

    Shapes: ``w (N, rows, A) float32``, ``traj (E, T + 1, M, 2)``, ``rand (E, T, N, 2)``.
    """
    n = w.shape[0]
    n_a = w.shape[2]
    n_t = thr.shape[1]
    m = traj.shape[2]
    horizon = traj.shape[1] - 1
    pos = np.empty((n, 2))
    det = np.zeros((n, m), dtype=np.bool_)
    counts = np.zeros(m, dtype=np.int64)
    known = np.zeros(m, dtype=np.bool_)
    feat = np.empty(inv_width.shape[0])
    hbuf = np.empty(n_t, dtype=np.uint64)
    rows_cur = np.empty((n, n_t), dtype=np.int64)
    rows_nxt = np.empty((n, n_t), dtype=np.int64)
    q_cur = np.empty((n, n_a))
    q_nxt = np.empty((n, n_a))
    legal = np.zeros((n, n_a), dtype=np.bool_)  # legal actions at each agent's position
    n_legal = np.zeros(n, dtype=np.int64)
    act = np.empty(n, dtype=np.int64)
    rew = np.empty(n)
    phi_cur = np.zeros(n)
    phi_nxt = np.zeros(n)
    shaped = shaping_per_m != 0.0
    for e in range(traj.shape[0]):
        alpha = alpha0 * alpha_decay ** (ep0 + e)
        eps = eps0 * eps_decay ** (ep0 + e)
        step = alpha / n_t
        for j in range(n):
            pos[j, 0] = start_x
            pos[j, 1] = start_y
            n_legal[j] = legal_mask_k(start_x, start_y, deltas, area_x, area_y, legal[j])
        detect_k(pos, traj[e, 0], r0, det, counts)
        if shaped:
            for j in range(n):
                phi_cur[j] = potential_k(j, pos, traj[e, 0], det, counts, shaping_per_m)
        observe_k(pos, traj[e, 0], det, counts, share, empty_dist, inv_width, thr, mult, salt,
                  bits, w, known, feat, hbuf, rows_cur, q_cur, 0.0)
        f_total = 0.0
        for t in range(1, horizon + 1):
            for j in range(n):
                act[j] = select_action_k(q_cur[j], legal[j], n_legal[j], eps, rand[e, t - 1, j, 0],
                                         rand[e, t - 1, j, 1])
            for j in range(n):
                pos[j, 0] += deltas[act[j], 0]
                pos[j, 1] += deltas[act[j], 1]
            g = detect_k(pos, traj[e, t], r0, det, counts)
            f_total += g
            for j in range(n):
                if reward_d:
                    d = 0
                    for i in range(m):
                        if det[j, i] and counts[i] == 1:
                            d += 1
                    rew[j] = d
                else:
                    rew[j] = g
                if shaped:  # potential-based shaping: r + gamma Phi(s') - Phi(s)
                    phi_nxt[j] = potential_k(j, pos, traj[e, t], det, counts, shaping_per_m)
                    rew[j] += gamma * phi_nxt[j] - phi_cur[j]
            observe_k(pos, traj[e, t], det, counts, share, empty_dist, inv_width, thr, mult, salt,
                      bits, w, known, feat, hbuf, rows_nxt, q_nxt, float(t))
            for j in range(n):
                target = rew[j]
                if t < horizon:
                    n_legal[j] = legal_mask_k(pos[j, 0], pos[j, 1], deltas, area_x, area_y, legal[j])
                    qmax = -np.inf
                    for a in range(n_a):
                        if legal[j, a] and q_nxt[j, a] > qmax:
                            qmax = q_nxt[j, a]
                    target += gamma * qmax
                a_j = act[j]
                delta = target - q_cur[j, a_j]
                inc = step * delta
                # update the rows of s, and refresh Q(s', a_j) over the rows of s' in the same
                # pass: row k of s' can only coincide with row k of s (each tiling owns its own
                # block of rows), so the sum reads each weight after its update, in tiling order
                acc = 0.0
                for k in range(n_t):
                    ru = np.uint64(rows_cur[j, k])  # rows are >= 0: unsigned skips the wraparound
                    w[j, ru, a_j] = np.float32(np.float64(w[j, ru, a_j]) + inc)
                    acc += np.float64(w[j, np.uint64(rows_nxt[j, k]), a_j])
                q_nxt[j, a_j] = acc
            rows_cur, rows_nxt = rows_nxt, rows_cur
            q_cur, q_nxt = q_nxt, q_cur
            phi_cur, phi_nxt = phi_nxt, phi_cur
        out_f[e] = f_total


train_chunk = njit(_train_chunk)


def _greedy_episodes(
    w: np.ndarray, traj: np.ndarray, share: bool, r0: float, area_x: float, area_y: float,
    start_x: float, start_y: float, deltas: np.ndarray, empty_dist: float,
    inv_width: np.ndarray, thr: np.ndarray, mult: np.ndarray, salt: np.ndarray, bits: int,
    out_f: np.ndarray, out_pos: np.ndarray, out_act: np.ndarray, out_det: np.ndarray,
) -> None:
    """Fly the greedy policy on every episode; F into ``out_f (E,)``.

    When ``out_pos`` has shape ``(E, T + 1, N, 2)`` (and ``out_act (E, T, N)``,
    ``out_det (E, T + 1, N, M)``) the trajectories are recorded too; pass empty arrays
    (first dimension 0) to skip recording.
    """
    n = w.shape[0]
    n_a = w.shape[2]
    n_t = thr.shape[1]
    m = traj.shape[2]
    horizon = traj.shape[1] - 1
    record = out_pos.shape[0] > 0
    pos = np.empty((n, 2))
    det = np.zeros((n, m), dtype=np.bool_)
    counts = np.zeros(m, dtype=np.int64)
    known = np.zeros(m, dtype=np.bool_)
    feat = np.empty(inv_width.shape[0])
    hbuf = np.empty(n_t, dtype=np.uint64)
    rows = np.empty((n, n_t), dtype=np.int64)
    q = np.empty((n, n_a))
    legal = np.zeros(n_a, dtype=np.bool_)
    for e in range(traj.shape[0]):
        for j in range(n):
            pos[j, 0] = start_x
            pos[j, 1] = start_y
        detect_k(pos, traj[e, 0], r0, det, counts)
        if record:
            out_pos[e, 0] = pos
            out_det[e, 0] = det
        f_total = 0.0
        for t in range(1, horizon + 1):
            observe_k(pos, traj[e, t - 1], det, counts, share, empty_dist, inv_width, thr, mult,
                      salt, bits, w, known, feat, hbuf, rows, q, float(t - 1))
            for j in range(n):
                legal_mask_k(pos[j, 0], pos[j, 1], deltas, area_x, area_y, legal)
                a = greedy_action_k(q[j], legal)
                pos[j, 0] += deltas[a, 0]
                pos[j, 1] += deltas[a, 1]
                if record:
                    out_act[e, t - 1, j] = a
            f_total += detect_k(pos, traj[e, t], r0, det, counts)
            if record:
                out_pos[e, t] = pos
                out_det[e, t] = det
        out_f[e] = f_total


greedy_episodes = njit(_greedy_episodes)


def decayed(value0: float, decay: float, episode: int) -> float:
    """``value0 * decay**episode``, the per-episode schedule of alpha and epsilon."""
    return value0 * decay ** episode

