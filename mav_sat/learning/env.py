"""The ``search_track_v0`` PettingZoo ParallelEnv: one episode of the engine
(:class:`~mav_sat.learning.engine.SearchTrackSim`) behind the ``pettingzoo.ParallelEnv`` API,
agents ``uav_0 .. uav_{N-1}``. Step semantics are the engine's (see ``mav_sat.learning.engine``).

PettingZoo and gymnasium (the ``dev`` extra) are imported guarded; the engine works without
them. Must never import MAVLink code.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import operator
from collections.abc import Mapping
from typing import Any

import numpy as np

from mav_sat.learning.engine import SearchTrackSim, agent_name
from mav_sat.learning.episodes import Episodes, check_against_scenario, sample_episodes
from mav_sat.learning.features import DEFAULT_EMPTY_DISTANCE_M, N_FEATURES
from mav_sat.learning.render import RENDER_MODES, RenderMode, render_ansi, render_rgb
from mav_sat.learning.rewards import Reward
from mav_sat.learning.scenario import ENV_ID, Scenario

try:  # the adapter only; the engine works without the dev extra
    import gymnasium
    from gymnasium import spaces
    from pettingzoo import ParallelEnv

    _PZ_IMPORT_ERROR: ImportError | None = None
except ImportError as _exc:  # pragma: no cover - exercised only without the dev extra
    ParallelEnv = object  # placeholder base; SearchTrackParallelEnv.__init__ raises
    _PZ_IMPORT_ERROR = _exc

logger = logging.getLogger(__name__)


# -- PettingZoo adapter ------------------------------------------------------------------
def parallel_env(
    scenario: Scenario | None = None,
    reward: Reward = "D",
    episodes: Episodes | None = None,
    render_mode: RenderMode | None = None,
    *,
    empty_distance_m: float = DEFAULT_EMPTY_DISTANCE_M,
    observation_dtype: Any = np.float32,
    **scenario_overrides: Any,
) -> SearchTrackParallelEnv:
    """The ``search_track_v0`` PettingZoo ParallelEnv.

    Args:
        scenario: The scenario; default the paper's (N = 4, M = 2).
        reward: ``"G"`` (global) or ``"D"`` (difference) per-agent reward.
        episodes: Optional fixed episodes; resets replay them in order (cycling), and
            ``reset(seed=...)`` restarts at the first. Without it, each reset samples one
            episode from the env's ``np_random``.
        render_mode: ``None``, ``"ansi"`` (text grid) or ``"rgb_array"`` (numpy image).
        empty_distance_m: Mean-distance feature of an empty quadrant (as in training).
        observation_dtype: dtype of the ``"observation"`` Box (float32 by default; float64
            gives the features bit for bit, as the training kernel sees them).
        **scenario_overrides: Scenario fields to change, e.g. ``n_agents=2``.
    """
    sc = scenario if scenario is not None else Scenario()
    if scenario_overrides:
        known = {f.name for f in dataclasses.fields(Scenario)}
        unknown = sorted(set(scenario_overrides) - known)
        if unknown:
            raise ValueError(f"parallel_env: unknown Scenario field(s) {unknown}; "
                             f"known fields: {sorted(known)}")
        sc = sc.replace(**scenario_overrides)
    return SearchTrackParallelEnv(sc, reward=reward, episodes=episodes, render_mode=render_mode,
                                  empty_distance_m=empty_distance_m,
                                  observation_dtype=observation_dtype)


class SearchTrackParallelEnv(ParallelEnv):
    """One episode of :class:`SearchTrackSim` behind the PettingZoo ParallelEnv API.

    Per agent: observation ``{"observation": Box(18), "action_mask": Box(0, 1, (A,), int8)}``,
    action ``Discrete(A)``; rewards G or D; ``terminations`` always False, ``truncations``
    True at ``t = T`` (then ``agents`` empties). Infos per agent: ``t``, ``detections`` (the
    agent's own ``(M,)`` bool row), ``team_detections`` (``(M,)`` bool, any agent),
    ``G`` (targets detected now) and ``F_so_far`` (``sum_{s<=t} G_s``).

    An illegal action (a move leaving the area) raises ``ValueError`` naming the agent, the
    action and the position; it is never silently mapped to "stay".
    """

    metadata = {"name": ENV_ID, "render_modes": list(RENDER_MODES), "is_parallelizable": True,
                "render_fps": 1}

    def __init__(self, scenario: Scenario, reward: Reward = "D", episodes: Episodes | None = None,
                 render_mode: RenderMode | None = None,
                 empty_distance_m: float = DEFAULT_EMPTY_DISTANCE_M,
                 observation_dtype: Any = np.float32) -> None:
        if _PZ_IMPORT_ERROR is not None:
            raise ImportError(
                "SearchTrackParallelEnv needs pettingzoo and gymnasium; install the dev extra: "
                "pip install 'mav_sat[dev]' (the engine SearchTrackSim works without them)"
            ) from _PZ_IMPORT_ERROR
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode must be None or one of {RENDER_MODES}, got {render_mode!r}")
        if episodes is not None:
            if not isinstance(episodes, Episodes) or len(episodes) < 1:
                raise ValueError("episodes must be a non-empty mav_sat.learning.episodes.Episodes "
                                 "(e.g. sample_episodes(scenario, n, seed)) or None")
            check_against_scenario(episodes, scenario)
        dtype = np.dtype(observation_dtype)
        if dtype not in (np.float32, np.float64):
            raise ValueError(f"observation_dtype must be float32 or float64, got {dtype}")
        self.scenario = scenario
        self.reward = reward
        self.render_mode = render_mode
        self.episodes = episodes
        self.sim = SearchTrackSim(scenario, reward, empty_distance_m)
        self.possible_agents = [agent_name(j) for j in range(scenario.n_agents)]
        self.agents: list[str] = []
        self._index = {a: j for j, a in enumerate(self.possible_agents)}
        self._obs_dtype = dtype
        obs_space = self._make_observation_space(dtype)
        self.observation_spaces = {a: obs_space[a] for a in self.possible_agents}
        self.action_spaces = {a: spaces.Discrete(scenario.n_actions) for a in self.possible_agents}
        # global state (agent then target positions, m): targets stay inside the area when
        # they hover at their POI, and may fly out of it otherwise
        n2, m2 = 2 * scenario.n_agents, 2 * scenario.n_targets
        area = np.array([scenario.area_x_m, scenario.area_y_m])
        t_lo = np.zeros(m2) if scenario.target_hover else np.full(m2, -np.inf)
        t_hi = np.tile(area, scenario.n_targets) if scenario.target_hover else np.full(m2, np.inf)
        self.state_space = spaces.Box(np.concatenate([np.zeros(n2), t_lo]),
                                      np.concatenate([np.tile(area, scenario.n_agents), t_hi]),
                                      dtype=np.float64)
        self.np_random: np.random.Generator | None = None
        self.np_random_seed: int | None = None
        self.episode: Episodes | None = None
        self._cursor = 0

    def _make_observation_space(self, dtype: np.dtype) -> dict[str, Any]:
        sc = self.scenario
        e = self.sim.empty_distance_m
        diag = math.hypot(sc.area_x_m, sc.area_y_m)
        low = np.zeros(N_FEATURES)
        high = np.empty(N_FEATURES)
        high[0], high[1] = sc.area_x_m, sc.area_y_m
        high[2::4] = sc.n_targets
        high[4::4] = sc.n_agents - 1
        low[3::2], high[3::2] = min(0.0, e), max(diag, e)
        # one space object per agent: spaces are seeded per agent by PettingZoo's tests
        return {a: spaces.Dict({
            "observation": spaces.Box(low.astype(dtype), high.astype(dtype), dtype=dtype),
            "action_mask": spaces.Box(0, 1, shape=(sc.n_actions,), dtype=np.int8),
        }) for a in self.possible_agents}

    def observation_space(self, agent: str) -> Any:
        return self.observation_spaces[self._agent(agent)]

    def action_space(self, agent: str) -> Any:
        return self.action_spaces[self._agent(agent)]

    def _agent(self, agent: str) -> str:
        if agent not in self._index:
            raise KeyError(f"unknown agent {agent!r}; agents are {self.possible_agents}")
        return agent

    # -- API -----------------------------------------------------------------------------
    def reset(self, seed: int | None = None,
              options: Mapping[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        """Start an episode.

        ``seed`` rebuilds the env's one ``np_random = np.random.default_rng(seed)`` (so the
        first episode after ``reset(seed=s)`` is ``sample_episodes(scenario, 1, s)``) and
        restarts fixed ``episodes`` at the first. ``options={"episode": Episodes of 1}``
        replays that episode; other option keys are ignored (logged).
        """
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
            self.np_random_seed = int(seed)
            self._cursor = 0
        elif self.np_random is None:
            self.np_random = np.random.default_rng()
        opts = dict(options or {})
        given = opts.pop("episode", None)
        if opts:
            logger.warning("reset: ignoring unknown option(s) %s; known: ['episode']", sorted(opts))
        if given is not None:
            if not isinstance(given, Episodes) or len(given) != 1:
                what = f"Episodes of {len(given)}" if isinstance(given, Episodes) else type(given).__name__
                raise ValueError('options["episode"] must be an Episodes of exactly one episode '
                                 f"(e.g. episodes[k] or fig3_episode()), got {what}")
            episode = given
        elif self.episodes is not None:
            episode = self.episodes[self._cursor % len(self.episodes)]
            self._cursor += 1
        else:
            episode = sample_episodes(self.scenario, 1, self.np_random)
        self.sim.reset(episode)
        self.episode = episode
        self.agents = list(self.possible_agents)
        return self._observations(), self._infos()

    def step(self, actions: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, float], dict[str, bool],
                                                        dict[str, bool], dict[str, Any]]:
        """Move every live agent by its action; see the class docstring for what comes back."""
        if not self.agents:
            raise RuntimeError("step() with no live agents: the episode is over (truncated at t = T) "
                               "or reset() was never called; call reset()")
        missing = [a for a in self.agents if a not in actions]
        extra = [a for a in actions if a not in self._index or a not in self.agents]
        if missing or extra:
            raise ValueError(f"step() needs exactly one action per live agent {self.agents}; "
                             f"missing {missing}, unexpected {extra} (use 0 = stay to hold position)")
        n_a = self.scenario.n_actions
        acts = np.zeros((1, self.scenario.n_agents), dtype=np.int64)
        legal = self.sim.legal_masks()[0]
        for agent in self.agents:
            j = self._index[agent]
            try:
                a = operator.index(actions[agent])
            except TypeError:
                raise ValueError(f"action for {agent} must be an integer in [0, {n_a}), "
                                 f"got {actions[agent]!r}") from None
            if not 0 <= a < n_a:
                raise ValueError(f"action for {agent} must be in [0, {n_a}) "
                                 f"({', '.join(self.scenario.action_names)}), got {a}")
            if not legal[j, a]:
                raise ValueError(self.sim._illegal_message(j, a, self.sim.pos_m[0, j]))
            acts[0, j] = a
        rewards, _, done = self.sim.step(acts)
        live = list(self.agents)
        obs = self._observations()
        infos = self._infos()
        rew = {a: float(rewards[0, self._index[a]]) for a in live}
        terminations = dict.fromkeys(live, False)
        truncations = dict.fromkeys(live, bool(done))
        if done:
            self.agents = []
        return obs, rew, terminations, truncations, infos

    def _observations(self) -> dict[str, Any]:
        feats = self.sim.observations()[0].astype(self._obs_dtype)
        masks = self.sim.legal_masks()[0].astype(np.int8)
        return {a: {"observation": feats[j], "action_mask": masks[j]}
                for j, a in enumerate(self.possible_agents)}

    def _infos(self) -> dict[str, Any]:
        det = self.sim.det[0]
        team = np.any(det, axis=0)
        t, g, f = self.sim.t, int(self.sim.g[0]), int(self.sim.f[0])
        return {a: {"t": t, "detections": det[j].copy(), "team_detections": team.copy(),
                    "G": g, "F_so_far": f} for j, a in enumerate(self.possible_agents)}

    def state(self) -> np.ndarray:
        """Global state: agent positions then target positions at step ``t``, flat float64 (m)."""
        if self.episode is None:
            raise RuntimeError("state() before reset(); call reset() first")
        return np.concatenate([self.sim.pos_m[0].ravel(), self.sim.targets_m[0].ravel()])

    def render(self) -> str | np.ndarray | None:
        """``"ansi"``: a text grid (2 m cells, north up); ``"rgb_array"``: an ``(H, W, 3)`` uint8
        image (4 px per m) with each agent's detection disc."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='ansi' "
                                  "or 'rgb_array' to parallel_env()")
            return None
        if self.episode is None:
            raise RuntimeError("render() before reset(); call reset() first")
        if self.render_mode == "ansi":
            return render_ansi(self.scenario, self.sim.pos_m[0], self.sim.targets_m[0],
                               self.sim.det[0], self.sim.t, int(self.sim.f[0]))
        return render_rgb(self.scenario, self.sim.pos_m[0], self.sim.targets_m[0], self.sim.det[0])

    def close(self) -> None:
        pass

