"""Episodes: where each rogue drone starts and which point of interest it flies to.

An episode is data: per target a start and a POI in the area frame (m). Episodes are either
sampled from a seed (:func:`sample_episodes`, the same for every tool: evaluate, optimal,
sitl, mission) or read from an episodes file (:func:`load_episodes_file`), a JSON list::

    [{"targets": [{"start": [0, 47], "poi": [21, 25]}, {"start": [50, 4], "poi": [28, 21]}]},
     ...]

Speeds and every other constant come from the :class:`~mav_sat.learning.scenario.Scenario`.
Imports numpy and ``mav_sat.learning.scenario`` only.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.fileio import atomic_write_text
from mav_sat.errors import UsageError, UserError
from mav_sat.learning.scenario import SIDES, Scenario, target_trajectories


@dataclass(frozen=True)
class Episodes:
    """A batch of ``E`` episodes as arrays (area frame, m).

    Attributes:
        starts_m: ``(E, M, 2)`` target start positions.
        pois_m: ``(E, M, 2)`` target POIs.
    """

    starts_m: np.ndarray
    pois_m: np.ndarray

    def __post_init__(self) -> None:
        s, p = np.asarray(self.starts_m), np.asarray(self.pois_m)
        if s.ndim != 3 or s.shape[-1] != 2 or s.shape != p.shape:
            raise ValueError(
                f"Episodes: starts_m and pois_m must both have shape (E, M, 2); "
                f"got {s.shape} and {p.shape}"
            )

    def __len__(self) -> int:
        return int(self.starts_m.shape[0])

    @property
    def n_targets(self) -> int:
        return int(self.starts_m.shape[1])

    def __getitem__(self, idx: int | slice | np.ndarray) -> Episodes:
        if isinstance(idx, (int, np.integer)):
            i = range(len(self))[int(idx)]
            idx = slice(i, i + 1)
        return Episodes(self.starts_m[idx], self.pois_m[idx])

    def trajectories(self, scenario: Scenario) -> np.ndarray:
        """Target positions at steps ``0..T``: ``(E, T + 1, M, 2)``."""
        check_against_scenario(self, scenario)
        return target_trajectories(scenario, self.starts_m, self.pois_m)

    def to_json_obj(self) -> list[dict[str, Any]]:
        return [
            {
                "targets": [
                    {"start": [float(v) for v in self.starts_m[e, i]],
                     "poi": [float(v) for v in self.pois_m[e, i]]}
                    for i in range(self.n_targets)
                ]
            }
            for e in range(len(self))
        ]

    @staticmethod
    def concat(parts: list[Episodes]) -> Episodes:
        return Episodes(np.concatenate([p.starts_m for p in parts]),
                        np.concatenate([p.pois_m for p in parts]))


def check_against_scenario(episodes: Episodes, scenario: Scenario) -> None:
    """Raise ``ValueError`` if the episodes do not fit the scenario (target count, area)."""
    if episodes.n_targets != scenario.n_targets:
        raise ValueError(
            f"episodes have {episodes.n_targets} target(s) but the scenario has "
            f"n_targets={scenario.n_targets}; use episodes made for this scenario"
        )


def sample_episodes(scenario: Scenario, n: int, seed: int | np.random.Generator) -> Episodes:
    """Sample ``n`` episodes of the scenario's target model.

    Target ``i`` enters from its side (``scenario.target_entry``) at a uniform position along
    it; its POI is uniform in the centred ``poi_box_m`` square. The same seed always gives the
    same episodes, for every tool.
    """
    if n < 0:
        raise ValueError(f"number of episodes must be >= 0, got {n}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    m = scenario.n_targets
    ax, ay = scenario.area_x_m, scenario.area_y_m
    along = rng.uniform(0.0, 1.0, size=(n, m))
    poi_u = rng.uniform(0.0, 1.0, size=(n, m, 2))
    starts = np.empty((n, m, 2))
    for i in range(m):
        side = _side_of(scenario, i)
        if side == "west":
            starts[:, i] = np.stack([np.zeros(n), along[:, i] * ay], axis=-1)
        elif side == "east":
            starts[:, i] = np.stack([np.full(n, ax), along[:, i] * ay], axis=-1)
        elif side == "south":
            starts[:, i] = np.stack([along[:, i] * ax, np.zeros(n)], axis=-1)
        else:
            starts[:, i] = np.stack([along[:, i] * ax, np.full(n, ay)], axis=-1)
    half = scenario.poi_box_m / 2.0
    lo = np.array([ax / 2.0 - half, ay / 2.0 - half])
    pois = lo + poi_u * scenario.poi_box_m
    return Episodes(starts, pois)


def _side_of(scenario: Scenario, i: int) -> str:
    if scenario.target_entry == "west_east":
        return "west" if i % 2 == 0 else "east"
    return SIDES[i % len(SIDES)]


def fig3_episode() -> Episodes:
    """The paper's Fig. 3 example: targets from [0, 47] and [50, 4] to POIs [21, 25], [28, 21]."""
    return Episodes(np.array([[[0.0, 47.0], [50.0, 4.0]]]), np.array([[[21.0, 25.0], [28.0, 21.0]]]))


# -- files -------------------------------------------------------------------------------
class EpisodesFileError(UserError, ValueError):
    """An episodes file that cannot be used, with the episode and field at fault."""


def parse_episodes(obj: Any, scenario: Scenario, source: str = "episodes") -> Episodes:
    """Validate a decoded episodes JSON object against the scenario.

    Raises:
        EpisodesFileError: naming the episode index and field that is wrong.
    """
    if not isinstance(obj, list) or not obj:
        raise EpisodesFileError(f"{source}: expected a non-empty JSON list of episodes, got {type(obj).__name__}"
                                + ("" if not isinstance(obj, list) else " with no episodes"))
    m = scenario.n_targets
    starts = np.empty((len(obj), m, 2))
    pois = np.empty((len(obj), m, 2))
    for e, ep in enumerate(obj):
        where = f"{source}: episode {e}"
        if not isinstance(ep, dict) or "targets" not in ep:
            raise EpisodesFileError(f'{where}: expected an object with a "targets" list')
        extra = sorted(set(ep) - {"targets"})
        if extra:
            raise EpisodesFileError(f'{where}: unknown field(s) {extra}; only "targets" is allowed')
        tg = ep["targets"]
        if not isinstance(tg, list) or len(tg) != m:
            n_got = len(tg) if isinstance(tg, list) else type(tg).__name__
            raise EpisodesFileError(f"{where}: targets must be a list of {m} target(s) "
                                    f"(scenario n_targets={m}), got {n_got}")
        for i, t in enumerate(tg):
            tw = f"{where}, target {i}"
            if not isinstance(t, dict) or set(t) != {"start", "poi"}:
                got = sorted(t) if isinstance(t, dict) else type(t).__name__
                raise EpisodesFileError(f'{tw}: expected exactly the fields "start" and "poi", got {got}')
            for key, out in (("start", starts), ("poi", pois)):
                v = t[key]
                if (not isinstance(v, list) or len(v) != 2
                        or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in v)):
                    raise EpisodesFileError(f"{tw}, field {key}: expected [x, y] in metres, got {v!r}")
                x, y = float(v[0]), float(v[1])
                if not (math.isfinite(x) and math.isfinite(y)):
                    raise EpisodesFileError(f"{tw}, field {key}: coordinates must be finite, got {v!r}")
                if not (0.0 <= x <= scenario.area_x_m and 0.0 <= y <= scenario.area_y_m):
                    raise EpisodesFileError(
                        f"{tw}, field {key}: {v!r} is outside the area "
                        f"[0, {scenario.area_x_m:g}] x [0, {scenario.area_y_m:g}] m")
                out[e, i] = (x, y)
    return Episodes(starts, pois)


def load_episodes_file(path: str | os.PathLike[str], scenario: Scenario) -> Episodes:
    """Read and validate an episodes file (see module docstring)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise EpisodesFileError(f"cannot read episodes file {p}: {exc.strerror or exc}") from exc
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise EpisodesFileError(f"{p}: not valid JSON ({exc.msg} at line {exc.lineno}, column {exc.colno})") from exc
    return parse_episodes(obj, scenario, source=str(p))


def save_episodes_file(path: str | os.PathLike[str], episodes: Episodes) -> None:
    """Write episodes as an episodes file, atomically."""
    atomic_write_text(path, json.dumps(episodes.to_json_obj(), indent=1) + "\n")


def resolve_episodes(
    scenario: Scenario, n: int | None, seed: int | None, episodes_file: str | os.PathLike[str] | None,
    default_n: int = 1000, default_seed: int = 12345,
) -> Episodes:
    """The CLI rule shared by every tool: an episodes file, or ``n`` episodes from ``seed``."""
    if episodes_file is not None:
        if n is not None or seed is not None:
            raise UsageError("give either --episodes-file or --episodes/--seed, not both")
        return load_episodes_file(episodes_file, scenario)
    return sample_episodes(scenario, default_n if n is None else n,
                           default_seed if seed is None else seed)
