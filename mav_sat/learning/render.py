"""Drawings of the simulator's state (numpy only): a text grid (``ansi``) and an RGB image."""

from __future__ import annotations

import math
from typing import Literal, get_args

import numpy as np

from mav_sat.learning.scenario import ENV_ID, Scenario

#: The environment's render modes (PettingZoo ``render_mode``).
RenderMode = Literal["ansi", "rgb_array"]
RENDER_MODES: tuple[RenderMode, ...] = get_args(RenderMode)


def _agent_char(j: int) -> str:
    digits = "0123456789abcdefghijklmnopqrstuvwxyz"
    return digits[j] if j < len(digits) else "@"


def render_ansi(scenario: Scenario, agents_m: np.ndarray, targets_m: np.ndarray, det: np.ndarray,
                t: int, f: int, cell_m: float = 2.0) -> str:
    """Text grid, north (max y) on top: agents by index (``0``, ``1``, ...), targets ``T``
    (``*`` when detected), ``#`` where several things share a cell."""
    nx = int(math.ceil(scenario.area_x_m / cell_m)) + 1
    ny = int(math.ceil(scenario.area_y_m / cell_m)) + 1
    grid = [["." for _ in range(nx)] for _ in range(ny)]

    def put(p: np.ndarray, ch: str) -> None:
        cx, cy = int(p[0] // cell_m), int(p[1] // cell_m)
        if 0 <= cx < nx and 0 <= cy < ny:
            row = ny - 1 - cy
            grid[row][cx] = ch if grid[row][cx] == "." else "#"

    seen = np.any(det, axis=0)
    for i, p in enumerate(targets_m):
        put(p, "*" if seen[i] else "T")
    for j, p in enumerate(agents_m):
        put(p, _agent_char(j))
    head = f"{ENV_ID} t={t}/{scenario.horizon_steps} G={int(seen.sum())} F={f}"
    return "\n".join([head] + ["".join(r) for r in grid]) + "\n"


def render_rgb(scenario: Scenario, agents_m: np.ndarray, targets_m: np.ndarray, det: np.ndarray,
               px_per_m: float = 4.0) -> np.ndarray:
    """``(H, W, 3)`` uint8 image of the area, north up: detection discs (light blue), agents
    (dark blue), targets (red, green when detected)."""
    w = int(round(scenario.area_x_m * px_per_m)) + 1
    h = int(round(scenario.area_y_m * px_per_m)) + 1
    img = np.full((h, w, 3), 255, dtype=np.uint8)
    xs = (np.arange(w) + 0.5) / px_per_m
    ys = (h - np.arange(h) - 0.5) / px_per_m
    gx, gy = np.meshgrid(xs, ys)
    r0 = scenario.detection_radius_m
    for p in agents_m:
        img[(gx - p[0]) ** 2 + (gy - p[1]) ** 2 <= r0 * r0] = (205, 225, 250)
    seen = np.any(det, axis=0)
    dot = max(1.0, 1.0 * px_per_m) / px_per_m
    for i, p in enumerate(targets_m):
        colour = (40, 170, 60) if seen[i] else (220, 40, 40)
        img[(np.abs(gx - p[0]) <= dot) & (np.abs(gy - p[1]) <= dot)] = colour
    for p in agents_m:
        img[(gx - p[0]) ** 2 + (gy - p[1]) ** 2 <= dot * dot] = (20, 40, 140)
    return img
