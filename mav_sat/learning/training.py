"""Training runs: seeding, chunks, learning curve, atomic checkpoints and resume.

One run trains the team of a :class:`~mav_sat.learning.scenario.Scenario` with the compiled kernel
(``mav_sat.learning.qlearning.train_chunk``) for ``TrainConfig.episodes`` episodes, in chunks of
``chunk_episodes``. All randomness comes from ``TrainConfig.seed`` through
``np.random.SeedSequence(seed).spawn(2)``: one stream samples the training episodes, one draws
the exploration uniforms. After every chunk the state (weights, both generators' states, the
curve so far) can be checkpointed atomically; resuming restores it exactly, so a killed run
resumed to the end gives the same final weights as an uninterrupted one.

Every ``eval_every`` episodes the greedy team is scored on fixed evaluation episodes (seed
``eval_seed``): that is the learning curve.
"""

from __future__ import annotations

import dataclasses
import io
import json
import logging
import os
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.fileio import atomic_write_bytes, atomic_write_text
from mav_sat._util.jit import require_numba
from mav_sat._util.validate import requirement
from mav_sat.errors import UserError
from mav_sat.learning.episodes import Episodes, sample_episodes
from mav_sat.learning.kernel_args import kernel_args, scene_args
from mav_sat.learning.method_names import DEVIATIONS
from mav_sat.learning.rewards import REWARDS, Reward
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoder, TileCoderConfig
from mav_sat.policy import Policy

log = logging.getLogger(__name__)
CHECKPOINT_VERSION = 1


class CheckpointError(UserError, ValueError):
    """A checkpoint beside ``--out`` that cannot be resumed (unreadable, other version, other run)."""


@dataclass(frozen=True)
class TrainConfig:
    """Q-learning hyper-parameters and the run's bookkeeping (defaults: the paper's).

    Attributes:
        reward: ``"G"`` (global) or ``"D"`` (difference) reward.
        episodes: Number of training episodes.
        seed: Seed of the run; the same seed gives the same weights, bit for bit.
        alpha0: Initial step size per update, shared over the active tiles (each weight
            moves by alpha / n_tilings).
        alpha_decay: Multiplicative decay of the step size per episode.
        epsilon0: Initial exploration probability.
        epsilon_decay: Multiplicative decay of epsilon per episode.
        gamma: Discount factor.
        q_init: Initial value of every Q(s, a) (spread evenly over the tiles).
        empty_distance_m: Mean distance that encodes an empty quadrant in the state (m).
        chunk_episodes: Episodes per kernel call; checkpoints fall on chunk boundaries.
        eval_every: Greedy evaluation of the team every this many episodes (the curve).
        eval_episodes: Number of fixed evaluation episodes for the curve.
        eval_seed: Seed of the curve's evaluation episodes.
        shaping_per_m: Weight of the potential-based shaping added to the reward during
            training, ``gamma Phi(s') - Phi(s)`` with ``Phi_j = -shaping_per_m * (distance of
            agent j to the nearest target no other agent detects)`` (true positions, a
            training-only signal; the policy's state is unchanged). 0 is the paper.
        method: Name of the learning method, stored in the policy metadata: ``"paper"`` (the
            paper's hyper-parameters) or a name of ``mav_sat.learning.methods.METHODS``.
    """

    reward: Reward = "D"
    episodes: int = 100_000
    seed: int = 0
    alpha0: float = 0.2
    alpha_decay: float = 0.99997
    epsilon0: float = 0.3
    epsilon_decay: float = 0.99997
    gamma: float = 0.9
    q_init: float = 0.0
    empty_distance_m: float = 0.0
    chunk_episodes: int = 1000
    eval_every: int = 2000
    eval_episodes: int = 200
    eval_seed: int = 2024
    shaping_per_m: float = 0.0
    method: str = "paper"

    def __post_init__(self) -> None:
        need = requirement("invalid TrainConfig")

        need(self.reward in REWARDS, f"reward must be one of {REWARDS}, got {self.reward!r}")
        need(isinstance(self.episodes, int) and self.episodes >= 1, f"episodes must be >= 1, got {self.episodes!r}")
        need(isinstance(self.seed, int) and self.seed >= 0, f"seed must be an integer >= 0, got {self.seed!r}")
        need(0 < self.alpha0 <= 1, f"alpha0 must be in (0, 1], got {self.alpha0!r}")
        need(0 < self.alpha_decay <= 1, f"alpha_decay must be in (0, 1], got {self.alpha_decay!r}")
        need(0 <= self.epsilon0 <= 1, f"epsilon0 must be in [0, 1], got {self.epsilon0!r}")
        need(0 < self.epsilon_decay <= 1, f"epsilon_decay must be in (0, 1], got {self.epsilon_decay!r}")
        need(0 <= self.gamma < 1, f"gamma must be in [0, 1), got {self.gamma!r}")
        need(np.isfinite(self.q_init), f"q_init must be finite, got {self.q_init!r}")
        need(np.isfinite(self.empty_distance_m), "empty_distance_m must be finite")
        need(np.isfinite(self.shaping_per_m) and self.shaping_per_m >= 0,
             f"shaping_per_m must be finite and >= 0, got {self.shaping_per_m!r}")
        need(isinstance(self.method, str) and self.method.replace("_", "").isalnum(),
             f"method must be a name of letters, digits and '_', got {self.method!r}")
        for name in ("chunk_episodes", "eval_every", "eval_episodes"):
            v = getattr(self, name)
            need(isinstance(v, int) and v >= 1, f"{name} must be an integer >= 1, got {v!r}")

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


@dataclass
class RunState:
    """Everything a checkpoint holds: weights, generator states, episodes done, curve."""

    weights: np.ndarray
    episodes_done: int
    episode_rng: np.random.Generator
    action_rng: np.random.Generator
    curve: list[dict[str, float]]
    wall_s: float = 0.0


def git_commit() -> str:
    """The source tree's commit (``+dirty`` when it has changes), or ``"unknown"``."""
    root = Path(__file__).resolve().parent.parent
    try:
        sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                             timeout=5, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=5, check=True).stdout.strip()
        return sha + ("+dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


class Trainer:
    """One training run of a team; drive it with :meth:`run`."""

    def __init__(self, scenario: Scenario, config: TrainConfig,
                 coder_config: TileCoderConfig | None = None) -> None:
        require_numba("training")
        from mav_sat.learning import qlearning  # compiled on first use

        self._ql = qlearning
        self.scenario = scenario
        self.config = config
        self.coder_config = coder_config or TileCoderConfig()
        self.coder = TileCoder.build(self.coder_config)
        self.eval_episodes = sample_episodes(scenario, config.eval_episodes, config.eval_seed)
        self._eval_traj = self.eval_episodes.trajectories(scenario)

    # -- state -------------------------------------------------------------------------
    def fresh_state(self) -> RunState:
        ep_ss, act_ss = np.random.SeedSequence(self.config.seed).spawn(2)
        sc, cfg = self.scenario, self.config
        w = np.full((sc.n_agents, self.coder_config.n_rows, sc.n_actions),
                    cfg.q_init / self.coder_config.n_tilings, dtype=np.float32)
        return RunState(w, 0, np.random.default_rng(ep_ss), np.random.default_rng(act_ss), [])

    def identity(self) -> dict[str, Any]:
        """What a checkpoint must match to be resumed by this run."""
        return {"scenario": self.scenario.to_dict(), "train_config": self.config.to_dict(),
                "tile_coder": self.coder_config.to_dict()}

    def save_checkpoint(self, state: RunState, path: Path) -> None:
        meta = {
            "checkpoint_version": CHECKPOINT_VERSION, **self.identity(),
            "episodes_done": state.episodes_done,
            "episode_rng": state.episode_rng.bit_generator.state,
            "action_rng": state.action_rng.bit_generator.state,
            "curve": state.curve, "wall_s": state.wall_s,
        }
        buf = io.BytesIO()
        np.savez(buf, weights=state.weights,
                 meta=np.frombuffer(json.dumps(meta).encode("utf-8"), dtype=np.uint8))
        atomic_write_bytes(path, buf.getvalue())

    def load_checkpoint(self, path: Path) -> RunState:
        try:
            with np.load(path, allow_pickle=False) as z:
                weights = z["weights"]
                meta = json.loads(bytes(z["meta"]).decode("utf-8"))
        except Exception as exc:  # any unreadable checkpoint: say so, never half-resume
            raise CheckpointError(f"checkpoint {path} is unreadable ({exc}); delete it to start over") from exc
        if meta.get("checkpoint_version") != CHECKPOINT_VERSION:
            raise CheckpointError(f"checkpoint {path} has version {meta.get('checkpoint_version')}, "
                             f"expected {CHECKPOINT_VERSION}")
        mine = self.identity()
        diff = [k for k in mine if meta.get(k) != mine[k]]
        if diff:
            raise CheckpointError(f"checkpoint {path} belongs to another run: {diff} differ; "
                             f"resume with the same arguments, or delete it")
        state = self.fresh_state()
        state.weights = weights
        state.episodes_done = int(meta["episodes_done"])
        state.episode_rng.bit_generator.state = meta["episode_rng"]
        state.action_rng.bit_generator.state = meta["action_rng"]
        state.curve = list(meta["curve"])
        state.wall_s = float(meta["wall_s"])
        return state

    # -- evaluation --------------------------------------------------------------------
    def greedy_f(self, weights: np.ndarray, traj: np.ndarray) -> np.ndarray:
        return greedy_scores(self.scenario, self.coder, weights, traj, self.config.empty_distance_m)

    # -- the loop ----------------------------------------------------------------------
    def run(
        self,
        state: RunState | None = None,
        checkpoint: Path | None = None,
        checkpoint_every: int = 10_000,
        progress: Callable[[int, dict[str, float]], None] | None = None,
        stop_after: int | None = None,
    ) -> RunState:
        """Train until ``config.episodes`` (or ``stop_after`` episodes in total, for tests).

        ``progress(episodes_done, stats)`` is called after every chunk.
        """
        sc, cfg = self.scenario, self.config
        args = kernel_args(sc, self.coder, cfg)
        st = state or self.fresh_state()
        end = cfg.episodes if stop_after is None else min(cfg.episodes, stop_after)
        last_ckpt = st.episodes_done
        if st.episodes_done == 0 and not st.curve:
            st.curve.append(self._curve_row(st, float("nan")))
        while st.episodes_done < end:
            chunk_start_wall_s = time.perf_counter()
            n = min(cfg.chunk_episodes, cfg.episodes - st.episodes_done)
            episodes = sample_episodes(sc, n, st.episode_rng)
            traj = episodes.trajectories(sc)
            rand = st.action_rng.random((n, sc.horizon_steps, sc.n_agents, 2))
            f = np.empty(n)
            self._ql.train_chunk(st.weights, traj, rand, st.episodes_done, *args.train, f)
            st.episodes_done += n
            st.wall_s += time.perf_counter() - chunk_start_wall_s
            row = None
            if st.episodes_done % cfg.eval_every == 0 or st.episodes_done == cfg.episodes:
                row = self._curve_row(st, float(f.mean()))
                st.curve.append(row)
            if checkpoint is not None and (st.episodes_done - last_ckpt >= checkpoint_every
                                           or st.episodes_done == end):
                self.save_checkpoint(st, checkpoint)
                last_ckpt = st.episodes_done
            if progress is not None:
                progress(st.episodes_done, row or {"train_f": float(f.mean())})
        return st

    def _curve_row(self, st: RunState, train_f: float) -> dict[str, float]:
        f = self.greedy_f(st.weights, self._eval_traj)
        cfg = self.config
        return {"episode": st.episodes_done, "train_f": train_f, "eval_f": float(f.mean()),
                "eval_f_std": float(f.std()),
                "alpha": cfg.alpha0 * cfg.alpha_decay ** st.episodes_done,
                "epsilon": cfg.epsilon0 * cfg.epsilon_decay ** st.episodes_done,
                "wall_s": round(st.wall_s, 3)}

    def policy(self, st: RunState, evaluation: dict[str, Any] | None = None) -> Policy:
        method = {"name": self.config.method,
                  "deviation": DEVIATIONS.get(self.config.method, "unknown method")}
        return Policy(scenario=self.scenario, coder_config=self.coder_config, weights=st.weights,
                      reward=self.config.reward, empty_distance_m=self.config.empty_distance_m,
                      train_config=self.config.to_dict(), seed=self.config.seed, commit=git_commit(),
                      evaluation=evaluation or {},
                      extra={"train_wall_s": round(st.wall_s, 2), "method": method})


def greedy_scores(scenario: Scenario, coder: TileCoder, weights: np.ndarray, traj: np.ndarray,
                  empty_distance_m: float, record: bool = False) -> Any:
    """F of the greedy team on each episode of ``traj``; with ``record``, also
    ``(positions (E, T+1, N, 2), actions (E, T, N), detections (E, T+1, N, M))``.

    Uses the compiled kernel when numba is installed, else the plain reference (slow).
    """
    from mav_sat._util.jit import HAVE_NUMBA

    sc = scenario
    e, t1, m = traj.shape[0], traj.shape[1], traj.shape[2]
    n = weights.shape[0]
    if not HAVE_NUMBA:
        from mav_sat.learning.qlearning_reference import greedy_reference

        if record:
            raise RuntimeError("recording greedy trajectories needs numba: pip install 'mav_sat[train]'")
        return greedy_reference(sc, coder, weights, traj, empty_distance_m)[0]
    from mav_sat.learning import qlearning

    f = np.empty(e)
    if record:
        pos = np.empty((e, t1, n, 2))
        act = np.empty((e, t1 - 1, n), dtype=np.int64)
        det = np.empty((e, t1, n, m), dtype=np.bool_)
    else:
        pos, act, det = (np.empty((0, 1, 1, 2)), np.empty((0, 1, 1), dtype=np.int64),
                         np.empty((0, 1, 1, 1), dtype=np.bool_))
    qlearning.greedy_episodes(weights, traj, *scene_args(sc, coder, empty_distance_m), f, pos, act, det)
    return (f, pos, act, det) if record else f


def evaluate_policy(policy: Policy, episodes: Episodes) -> np.ndarray:
    """Greedy F of ``policy`` on each of ``episodes``."""
    traj = episodes.trajectories(policy.scenario)
    return greedy_scores(policy.scenario, policy.coder, policy.weights, traj, policy.empty_distance_m)


def write_curve(curve: list[dict[str, float]], csv_path: Path, png_path: Path | None, title: str) -> None:
    """The learning curve as CSV (always) and PNG (when matplotlib is installed)."""
    cols = ["episode", "train_f", "eval_f", "eval_f_std", "alpha", "epsilon", "wall_s"]
    lines = [",".join(cols)] + [",".join(f"{row[c]:.6g}" for c in cols) for row in curve]
    atomic_write_text(csv_path, "\n".join(lines) + "\n")
    if png_path is None:
        return
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        log.warning("matplotlib not installed (viz extra): no curve PNG")
        return
    ep = np.array([r["episode"] for r in curve])
    ev = np.array([r["eval_f"] for r in curve])
    sd = np.array([r["eval_f_std"] for r in curve])
    tr = np.array([r["train_f"] for r in curve])
    fig, ax = plt.subplots(figsize=(7, 4), dpi=110)
    ax.plot(ep, tr, color="0.6", lw=1, label="training episodes (exploring)")
    ax.plot(ep, ev, color="C0", lw=2, label="greedy team, fixed evaluation episodes")
    ax.fill_between(ep, ev - sd, ev + sd, color="C0", alpha=0.15, label="± 1 std over episodes")
    ax.set_xlabel("training episode")
    ax.set_ylabel("F (targets detected, summed over steps)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(png_path, buf.getvalue())


def sidecar_paths(out: Path) -> dict[str, Path]:
    """Files that live beside a policy ``out``: checkpoint and learning curve."""
    stem = out.with_suffix("")
    return {"checkpoint": Path(f"{stem}.ckpt.npz"), "curve_csv": Path(f"{stem}.curve.csv"),
            "curve_png": Path(f"{stem}.curve.png")}


def remove_quietly(path: Path) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass
