"""The training grid (agents x rewards x runs) and the tasks it is made of.

Seeds are derived, never drawn: run ``r`` of every (N, reward) cell trains with
``TrainConfig.seed = base_seed + r`` (so G and D, N = 2 and N = 4 of the same run see the same
training episodes: common random numbers make the comparison paired), and its greedy policy is
scored on ``final_eval_episodes`` episodes sampled with seed
``EVAL_SEED_OFFSET + base_seed + r`` — the same episodes for every cell of run ``r``, and the
ones P1 is solved on. ``mav-sat evaluate --policy P --episodes K --seed S`` gives the same
number. Every seed is recorded in the task's payload and in its policy file.

``--set key=value`` overrides a field of :class:`~mav_sat.learning.training.TrainConfig`,
:class:`~mav_sat.learning.scenario.Scenario` or :class:`~mav_sat.learning.tiles.TileCoderConfig` (optionally
qualified: ``train.gamma``, ``scenario.detection_radius_m``, ``coder.n_tilings``); values are
parsed by the field's type and validated by building the configs before anything runs.

Task functions (:func:`train_task`, :func:`p1_task`) run in workers; they return bytes and
JSON and write nothing themselves (see :mod:`mav_sat.experiments.harness.sweep.engine`). Every task
carries the code version of its function (:mod:`mav_sat.experiments.harness.sweep.codeversion`), so a
result made by other code runs again.
"""

from __future__ import annotations

import dataclasses
import hashlib
import tempfile
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat.experiments.harness.sweep.codeversion import code_version
from mav_sat.experiments.harness.sweep.engine import Task, TaskOutput
from mav_sat.learning.rewards import REWARDS, Reward
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoderConfig
from mav_sat.learning.training import TrainConfig
from mav_sat.policy import Policy

EVAL_SEED_OFFSET = 1_000_000
#: Fields the grid itself sets (with the flag to use instead of ``--set``).
RESERVED = {"n_agents": "--agents", "n_targets": "--targets", "reward": "--reward",
            "episodes": "--episodes", "seed": "--seed (the base seed; run r uses base + r)",
            "env_id": "nothing (it is this code's environment version)"}
_GROUPS: dict[str, type] = {"train": TrainConfig, "scenario": Scenario, "coder": TileCoderConfig}


# -- --set key=value ----------------------------------------------------------------------
@dataclass(frozen=True)
class Overrides:
    """Field overrides per config class, already parsed to the fields' types."""

    train: dict[str, Any] = field(default_factory=dict)
    scenario: dict[str, Any] = field(default_factory=dict)
    coder: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {"train": dict(self.train), "scenario": {k: list(v) if isinstance(v, tuple) else v
                                                         for k, v in self.scenario.items()},
                "coder": dict(self.coder)}


def _parse_value(text: str, typ: Any, key: str) -> Any:
    def bad(what: str) -> ValueError:
        return ValueError(f"--set {key}={text}: {what}")

    origin = typing.get_origin(typ)
    if typ is bool:
        low = text.strip().lower()
        if low in ("1", "true", "yes", "on"):
            return True
        if low in ("0", "false", "no", "off"):
            return False
        raise bad("expected a boolean (true/false)")
    if typ is int:
        try:
            return int(text, 0)
        except ValueError:
            raise bad("expected an integer") from None
    if typ is float:
        try:
            return float(text)
        except ValueError:
            raise bad("expected a number") from None
    if typ is str:
        return text
    if origin is tuple:
        args = typing.get_args(typ)
        parts = [p for p in text.replace("[", "").replace("]", "").split(",") if p.strip()]
        n_fixed = None if (len(args) == 2 and args[1] is Ellipsis) else len(args)
        if n_fixed is not None and len(parts) != n_fixed:
            raise bad(f"expected {n_fixed} comma-separated numbers")
        try:
            return tuple(float(p) for p in parts)
        except ValueError:
            raise bad("expected comma-separated numbers") from None
    raise bad(f"fields of type {typ} cannot be set from the command line")


def parse_overrides(items: typing.Iterable[str]) -> Overrides:
    """Parse ``key=value`` strings into :class:`Overrides`.

    Raises:
        ValueError: malformed item, unknown or reserved key, value of the wrong type.
    """
    out: dict[str, dict[str, Any]] = {g: {} for g in _GROUPS}
    fields_of = {g: {f.name: f for f in dataclasses.fields(c)} for g, c in _GROUPS.items()}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"--set expects key=value, got {item!r}")
        group, dot, name = key.rpartition(".")
        if dot and group not in _GROUPS:
            raise ValueError(f"--set {key}: unknown group {group!r}; use one of {sorted(_GROUPS)} "
                             f"or a bare field name")
        if name in RESERVED:
            raise ValueError(f"--set {key}: set by the grid; use {RESERVED[name]}")
        owners = [g for g in ([group] if dot else _GROUPS) if name in fields_of[g]]
        if not owners:
            known = sorted(n for g in _GROUPS for n in fields_of[g] if n not in RESERVED)
            raise ValueError(f"--set {key}: unknown field {name!r}; known fields: {', '.join(known)}")
        if len(owners) > 1:
            raise ValueError(f"--set {key}: field of {owners}; qualify it, e.g. {owners[0]}.{name}")
        g = owners[0]
        hints = typing.get_type_hints(_GROUPS[g])
        out[g][name] = _parse_value(value, hints[name], key)
    return Overrides(**out)


# -- the grid -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Grid:
    """A sweep: every (N, reward) pair trained ``runs`` times.

    Attributes:
        agents: Team sizes ``N``.
        rewards: Rewards (``"G"``, ``"D"``).
        runs: Independent runs per (N, reward).
        episodes: Training episodes per run.
        targets: Number of targets ``M``.
        base_seed: Run ``r`` trains with seed ``base_seed + r``.
        final_eval_episodes: Episodes the final greedy policy of each run is scored on.
        overrides: ``--set`` field overrides.
    """

    agents: tuple[int, ...] = (2, 4)
    rewards: tuple[Reward, ...] = ("G", "D")
    runs: int = 20
    episodes: int = 100_000
    targets: int = 2
    base_seed: int = 0
    final_eval_episodes: int = 1000
    overrides: Overrides = field(default_factory=Overrides)

    def __post_init__(self) -> None:
        if not self.agents or any(not isinstance(n, int) or n < 1 for n in self.agents):
            raise ValueError(f"agents must be integers >= 1, got {self.agents!r}")
        if len(set(self.agents)) != len(self.agents):
            raise ValueError(f"agents are repeated: {self.agents!r}")
        if not self.rewards or any(r not in REWARDS for r in self.rewards) \
                or len(set(self.rewards)) != len(self.rewards):
            raise ValueError(f"rewards must be distinct values of {REWARDS}, got {self.rewards!r}")
        for name in ("runs", "episodes", "final_eval_episodes"):
            v = getattr(self, name)
            if not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {v!r}")
        if not isinstance(self.base_seed, int) or self.base_seed < 0:
            raise ValueError(f"base seed must be an integer >= 0, got {self.base_seed!r}")
        # build every config once so a bad --set fails here, naming the field
        for n in self.agents:
            self.scenario(n)
        for r in self.rewards:
            self.train_config(r, 0)
        self.coder_config()

    def scenario(self, n_agents: int) -> Scenario:
        return Scenario(n_agents=n_agents, n_targets=self.targets, **self.overrides.scenario)

    def seed(self, run: int) -> int:
        return self.base_seed + run

    def eval_seed(self, run: int) -> int:
        return EVAL_SEED_OFFSET + self.base_seed + run

    def train_config(self, reward: Reward, run: int) -> TrainConfig:
        return TrainConfig(reward=reward, episodes=self.episodes, seed=self.seed(run), **self.overrides.train)

    def coder_config(self) -> TileCoderConfig:
        return TileCoderConfig(**self.overrides.coder)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["overrides"] = self.overrides.to_dict()
        return d

    # -- tasks ----------------------------------------------------------------------------
    def train_key(self, n_agents: int, reward: str, run: int) -> str:
        return f"train/N{n_agents}_{reward}/run{run:03d}"

    def p1_key(self, n_agents: int, run: int | None) -> str:
        return f"p1/N{n_agents}/" + ("curve" if run is None else f"run{run:03d}")

    def train_tasks(self) -> list[Task]:
        tasks = []
        coder = dataclasses.asdict(self.coder_config())
        for n in self.agents:
            sc = self.scenario(n)
            for reward in self.rewards:
                for r in range(self.runs):
                    cfg = self.train_config(reward, r)
                    payload = {"kind": "train", "agents": n, "targets": self.targets, "reward": reward,
                               "run": r, "seed": cfg.seed, "scenario": sc.to_dict(),
                               "train_config": cfg.to_dict(), "tile_coder": coder,
                               "final_eval": {"episodes": self.final_eval_episodes,
                                              "seed": self.eval_seed(r)}}
                    cost = self.episodes * (1e-5 + 2e-5 * n) + 1e-3 * self.final_eval_episodes
                    tasks.append(Task(self.train_key(n, reward, r), train_task, payload, cost,
                                      code_version(train_task)))
        return tasks

    def p1_tasks(self, curve: bool = True) -> list[Task]:
        """P1 on each run's evaluation episodes, and (``curve``) on the learning curve's."""
        tasks = []
        for n in self.agents:
            sc = self.scenario(n)
            for r in range(self.runs):
                payload = {"kind": "p1", "agents": n, "targets": self.targets, "run": r,
                           "scenario": sc.to_dict(),
                           "episodes": {"n": self.final_eval_episodes, "seed": self.eval_seed(r)}}
                tasks.append(Task(self.p1_key(n, r), p1_task, payload, 1.5e-3 * self.final_eval_episodes,
                                  code_version(p1_task)))
            if curve:
                cfg = self.train_config(self.rewards[0], 0)
                payload = {"kind": "p1", "agents": n, "targets": self.targets, "run": None,
                           "scenario": sc.to_dict(),
                           "episodes": {"n": cfg.eval_episodes, "seed": cfg.eval_seed}}
                tasks.append(Task(self.p1_key(n, None), p1_task, payload, 1.5e-3 * cfg.eval_episodes,
                                  code_version(p1_task)))
        return tasks


# -- what the workers run --------------------------------------------------------------------
def visit_histogram(scenario: Scenario, agents_m: np.ndarray) -> np.ndarray:
    """Visits of 1 m x 1 m cells centred on the integer points, summed over agents, episodes
    and the decision steps ``t = 1..T``; ``agents_m`` is ``(E, T + 1, N, 2)`` (area frame, m).

    Returns ``(nx, ny)`` integer counts, ``[ix, iy]`` the cell around ``(ix, iy)`` metres.
    """
    p = np.asarray(agents_m)[:, 1:].reshape(-1, 2)
    ex = np.arange(int(np.floor(scenario.area_x_m)) + 2) - 0.5
    ey = np.arange(int(np.floor(scenario.area_y_m)) + 2) - 0.5
    h, _, _ = np.histogram2d(p[:, 0], p[:, 1], bins=(ex, ey))
    return h.astype(np.int64)


def _policy_bytes(policy: Policy) -> bytes:
    from mav_sat.policy import save_policy

    with tempfile.TemporaryDirectory(prefix="mav_sat_task_") as tmp:
        path = Path(tmp) / "policy.npz"
        save_policy(policy, path)
        return path.read_bytes()


def weights_sha256(weights: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(weights).tobytes()).hexdigest()


def train_task(payload: dict[str, Any]) -> TaskOutput:
    """Train one run, score its greedy team on the run's evaluation episodes, return the policy."""
    from mav_sat.learning.episodes import sample_episodes
    from mav_sat.learning.training import Trainer, greedy_scores

    sc = Scenario.from_dict(payload["scenario"])
    cfg = TrainConfig(**payload["train_config"])
    coder_cfg = TileCoderConfig(**payload["tile_coder"])
    trainer = Trainer(sc, cfg, coder_cfg)
    state = trainer.run()
    policy = trainer.policy(state)
    ev = payload["final_eval"]
    episodes = sample_episodes(sc, ev["episodes"], ev["seed"])
    f, pos, _, _ = greedy_scores(sc, policy.coder, policy.weights, episodes.trajectories(sc),
                                 cfg.empty_distance_m, record=True)
    policy.evaluation = {"mean_f": float(f.mean()), "std_f": float(f.std()), "n_episodes": int(f.size),
                         "episodes_seed": ev["seed"]}
    metrics = {
        "agents": sc.n_agents, "reward": cfg.reward, "run": payload["run"], "seed": cfg.seed,
        "mean_f": float(f.mean()), "std_f": float(f.std()), "per_episode_f": [int(v) for v in f],
        "eval_episodes_seed": ev["seed"], "weights_sha256": weights_sha256(policy.weights),
        "train_wall_s": round(state.wall_s, 3), "curve": state.curve,
        "visits": visit_histogram(sc, pos).tolist(), "commit": policy.commit,
    }
    return TaskOutput(metrics=metrics, files={"policy.npz": _policy_bytes(policy)})


def p1_task(payload: dict[str, Any]) -> TaskOutput:
    """P1 (the optimum with known target trajectories) on the payload's episodes."""
    from mav_sat.learning.episodes import sample_episodes
    from mav_sat.optimal import solve_episodes

    sc = Scenario.from_dict(payload["scenario"])
    ep = payload["episodes"]
    res = solve_episodes(sc, sample_episodes(sc, ep["n"], ep["seed"]), method="auto")
    statuses = {s: res.status.count(s) for s in sorted(set(res.status))}
    methods = {s: res.method.count(s) for s in sorted(set(res.method))}
    metrics = {
        "agents": sc.n_agents, "run": payload["run"], "mean_f": res.mean_f, "std_f": res.std_f,
        "per_episode_f": [int(v) for v in res.per_episode_f], "episodes_seed": ep["seed"],
        "status": statuses, "method": methods, "all_optimal": res.all_optimal,
        "max_gap": float(np.max(res.gap)) if len(res.gap) else 0.0,
        "visits": visit_histogram(sc, np.moveaxis(res.trajectories_m, 1, 2)).tolist(),
    }
    return TaskOutput(metrics=metrics)


def cell_summary(grid: Grid, results: dict[str, dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (N, reward): mean and std over runs of the runs' mean greedy F (finished runs only)."""
    rows = []
    for n in grid.agents:
        for reward in grid.rewards:
            per_run = [results[k]["metrics"]["mean_f"] for r in range(grid.runs)
                       if (k := grid.train_key(n, reward, r)) in results]
            if per_run:
                rows.append({"agents": n, "reward": reward, "runs": len(per_run),
                             "mean_f": float(np.mean(per_run)), "std_f": float(np.std(per_run)),
                             "per_run_f": per_run})
    return rows

