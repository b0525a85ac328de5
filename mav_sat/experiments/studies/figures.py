"""The paper's figures from reproduction data: learning curves (Fig. 2), an example episode
(Fig. 3) and visit heat-maps (Fig. 4). Plotting only: every number comes in as an array;
nothing here trains, solves or reads run directories. Needs matplotlib (the ``viz`` extra).

All positions are in the area frame (m); images are written atomically as PNG.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.fileio import atomic_write_bytes

REWARD_COLOURS = {"G": "C1", "D": "C0"}
AGENT_COLOURS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C7", "C8", "C9")


def _plt() -> Any:
    try:
        import matplotlib
    except ImportError as exc:
        raise RuntimeError("figures need matplotlib: pip install 'mav_sat[viz]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> None:
    plt = _plt()
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def smooth_curves(curves: np.ndarray, size: int) -> np.ndarray:
    """Median filter of each run's curve along episodes (``curves``: ``(runs, points)``)."""
    from scipy.ndimage import median_filter

    if size <= 1:
        return curves.copy()
    return median_filter(curves, size=(1, size), mode="nearest")


def plot_learning_curves(
    path: Path, episodes: np.ndarray, curves: dict[str, np.ndarray], n_agents: int,
    filter_size: int, normaliser: float, paper: dict[str, float] | None = None,
) -> None:
    """Fig. 2: greedy F during training, normalised, median-filtered, mean and spread over runs.

    Args:
        episodes: ``(P,)`` training episode of each curve point.
        curves: reward -> ``(runs, P)`` greedy F on the fixed curve episodes.
        normaliser: P1 on the same episodes; the plotted value is ``F / normaliser``.
        paper: reward -> the paper's final F normalised the same way (drawn as a tick).
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7.2, 4.4), dpi=120)
    for reward, raw in curves.items():
        c = REWARD_COLOURS.get(reward, None)
        y = smooth_curves(raw / normaliser, filter_size)
        mean, sd = y.mean(axis=0), y.std(axis=0)
        ax.fill_between(episodes, np.clip(mean - sd, 0, 1), np.clip(mean + sd, 0, 1), color=c, alpha=0.2,
                        lw=0)
        ax.plot(episodes, mean, color=c, lw=2,
                label=f"reward {reward}: mean of {raw.shape[0]} runs (band: ± 1 std over runs)")
        if paper and reward in paper:
            ax.plot([episodes[-1]], [paper[reward]], marker="<", ms=9, color=c, ls="none", clip_on=False,
                    label=f"paper, Table 1, {reward}: {paper[reward]:.3f}")
    ax.axhline(1.0, color="k", ls="--", lw=1, label="P1 (optimum, known trajectories) = 1")
    ax.set_xlim(episodes[0], episodes[-1])
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("training episode")
    ax.set_ylabel("normalised F  (greedy team F / P1, same episodes)")
    ax.set_title(f"Learning curves, N = {n_agents} agents, M = 2 targets "
                 f"(median filter over {filter_size} points)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def plot_episode_periods(
    path: Path, agents_m: np.ndarray, targets_m: np.ndarray, detections: np.ndarray, pois_m: np.ndarray,
    area_m: tuple[float, float], radius_m: float, periods: Sequence[tuple[int, int]], title: str,
) -> None:
    """Fig. 3: one episode in time periods, one panel per period.

    Args:
        agents_m: ``(T + 1, N, 2)`` agent positions.
        targets_m: ``(T + 1, M, 2)`` target positions.
        detections: ``(T + 1, N, M)`` agent ``j`` detects target ``i`` at step ``t``.
        pois_m: ``(M, 2)`` the targets' points of interest.
        periods: ``(first, last)`` steps of each panel, inclusive.
    """
    plt = _plt()
    n, m = agents_m.shape[1], targets_m.shape[1]
    fig, axes = plt.subplots(1, len(periods), figsize=(5.0 * len(periods), 6.0), dpi=110, squeeze=False)
    for ax, (a, b) in zip(axes[0], periods, strict=True):
        sl = slice(a, b + 1)
        for i in range(m):
            tr = targets_m[sl, i]
            ax.plot(tr[:, 0], tr[:, 1], color="k", lw=1.2, ls="--", marker="^", ms=3.5,
                    label="targets (dashed, ▲ each step)" if i == 0 else None)
            ax.plot(*tr[-1], marker="^", ms=9, color="k")
            ax.add_patch(plt.Circle(tuple(tr[-1]), radius_m, fill=False, color="k", lw=0.8, ls=":"))
            ax.annotate(f"T{i + 1}", tr[-1], textcoords="offset points", xytext=(6, 6), fontsize=9)
            ax.plot(*pois_m[i], marker="x", ms=9, mew=2, color="0.4",
                    label="points of interest" if i == 0 else None)
        for j in range(n):
            c = AGENT_COLOURS[j % len(AGENT_COLOURS)]
            p = agents_m[sl, j]
            ax.plot(p[:, 0], p[:, 1], color=c, lw=1.6, marker=".", ms=4, label=f"uav_{j}")
            ax.plot(*p[0], marker="o", ms=8, mfc="white", mec=c, mew=2)
            ax.plot(*p[-1], marker="s", ms=8, color=c)
            steps = np.arange(a, b + 1)
            hit = detections[sl, j].any(axis=-1) & (steps >= 1)
            if hit.any():
                ax.plot(p[hit, 0], p[hit, 1], ls="none", marker="o", ms=9, mfc=c, mec="k", mew=1.2,
                        alpha=0.85)
        ax.plot([], [], ls="none", marker="o", ms=8, mfc="white", mec="0.3", mew=2, label="start of period")
        ax.plot([], [], ls="none", marker="s", ms=8, color="0.3", label="end of period")
        ax.plot([], [], ls="none", marker="o", ms=9, mfc="0.6", mec="k", mew=1.2,
                label="step with a detection")
        ax.plot([], [], ls=":", color="k", label=f"R0 = {radius_m:g} m at end of period")
        ax.set_xlim(0, area_m[0])
        ax.set_ylim(0, area_m[1])
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(f"t ∈ [{a}, {b}] s")
        ax.grid(alpha=0.25)
    handles, labels = axes[0][0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=min(6, len(labels)), fontsize=8, frameon=False)
    fig.suptitle(title, fontsize=11)
    fig.tight_layout(rect=(0, 0.1, 1, 1))
    _save(fig, path)


def plot_visit_maps(path: Path, maps: dict[str, np.ndarray], area_m: tuple[float, float], title: str) -> None:
    """Fig. 4: agent visits per square metre and episode, one panel per method, common scale.

    ``maps``: panel title -> ``(nx, ny)`` visits per 1 m x 1 m cell (centred on integer metres) per
    episode; shown on a log scale (the start cell and the POI box dominate a linear one).
    """
    from matplotlib.colors import LogNorm

    plt = _plt()
    positive = [v[v > 0] for v in maps.values() if np.any(v > 0)]
    vmax = max(float(p.max()) for p in positive)
    vmin = max(min(float(p.min()) for p in positive), vmax * 1e-4)
    fig, axes = plt.subplots(1, len(maps), figsize=(4.2 * len(maps) + 1.2, 4.4), dpi=110, squeeze=False,
                             layout="constrained")
    im = None
    for ax, (name, v) in zip(axes[0], maps.items(), strict=True):
        im = ax.imshow(np.where(v > 0, v, np.nan).T, origin="lower", cmap="viridis",
                       norm=LogNorm(vmin=vmin, vmax=vmax),
                       extent=(-0.5, v.shape[0] - 0.5, -0.5, v.shape[1] - 0.5))
        ax.set_facecolor("0.93")
        ax.set_xlim(-0.5, area_m[0] + 0.5)
        ax.set_ylim(-0.5, area_m[1] + 0.5)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(name, fontsize=10)
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.85,
                 label="visits per m² per episode (log scale)")
    fig.suptitle(title, fontsize=11)
    _save(fig, path)
