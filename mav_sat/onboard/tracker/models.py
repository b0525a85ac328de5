"""Motion and measurement models: 2-D constant velocity, position measurement.

State ``x = [x, vx, y, vy]`` (area frame: m, m/s; filterpy's ``order_by_dim`` layout).
Over ``dt`` (s)::

    F = [[1, dt, 0, 0],        Q = q * [[dt^3/3, dt^2/2, 0,      0     ],
         [0, 1,  0, 0],                 [dt^2/2, dt,     0,      0     ],
         [0, 0,  1, dt],                [0,      0,      dt^3/3, dt^2/2],
         [0, 0,  0, 1 ]]                [0,      0,      dt^2/2, dt    ]]

(continuous white-noise acceleration of spectral density ``q`` per axis, discretised
exactly, so two predictions of ``dt/2`` equal one of ``dt``). Measurements are area-frame
positions, ``z = H x`` with ``H = [[1, 0, 0, 0], [0, 0, 1, 0]]``.
"""

from __future__ import annotations

import numpy as np
from filterpy.common import Q_continuous_white_noise
from numpy.typing import NDArray

__all__ = ["DIM_X", "DIM_Z", "H", "IX_POS", "IX_VEL", "cv_transition", "cv_process_noise"]

DIM_X = 4
DIM_Z = 2
IX_POS = (0, 2)
"""Indices of (x, y) in the state."""
IX_VEL = (1, 3)
"""Indices of (vx, vy) in the state."""

H: NDArray[np.float64] = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])
H.setflags(write=False)


def cv_transition(dt_s: float) -> NDArray[np.float64]:
    """``F(dt)`` of the constant-velocity model (see module docstring)."""
    F = np.eye(DIM_X)
    F[0, 1] = F[2, 3] = dt_s
    return F


def cv_process_noise(dt_s: float, q: float) -> NDArray[np.float64]:
    """``Q(dt)`` of the continuous white-noise acceleration model, ``q`` in m^2/s^3."""
    return np.asarray(
        Q_continuous_white_noise(dim=2, dt=dt_s, spectral_density=q, block_size=2), dtype=np.float64
    )
