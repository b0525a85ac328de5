"""Policy files and the greedy action: what training writes and what a pursuer flies.

A policy file is one ``.npz`` (read with ``allow_pickle=False``) holding two arrays:

* ``weights``: ``(N, rows, A)`` float32, agent ``j``'s tile weights;
* ``meta``: UTF-8 JSON as uint8 bytes: ``format_version``, ``env_id``, ``scenario``,
  ``tile_coder``, ``features``, ``actions`` (names), ``reward``, ``train_config``, ``seed``,
  ``commit``, ``evaluation`` and ``checksum`` (SHA-256 over the weights' bytes and the
  metadata without the checksum).

:func:`load_policy` checks all of it and says exactly what does not match. The greedy action
(:meth:`Policy.greedy_action`) is the inference rule used onboard; it gives bit-identical
actions to the compiled evaluation in ``mav_sat.learning.qlearning.greedy_episodes``.

numpy only (plus the project's numpy-only modules): it runs on a companion computer.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.fileio import atomic_write_bytes
from mav_sat.learning.features import N_FEATURES, team_features
from mav_sat.learning.scenario import ENV_ID, Scenario
from mav_sat.learning.tiles import TileCoder, TileCoderConfig, tile_rows

FORMAT_VERSION = 1
_REQUIRED_META = ("format_version", "env_id", "scenario", "tile_coder", "features", "actions",
                  "reward", "train_config", "seed", "commit", "evaluation", "checksum")


class PolicyError(ValueError):
    """A policy file that cannot be used; the message says what is wrong and what was expected."""


@dataclass
class Policy:
    """A trained team policy: one weight table per agent, and everything needed to use it."""

    scenario: Scenario
    coder_config: TileCoderConfig
    weights: np.ndarray
    reward: str
    empty_distance_m: float = 0.0
    train_config: dict[str, Any] = field(default_factory=dict)
    seed: int | None = None
    commit: str = "unknown"
    evaluation: dict[str, Any] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.coder = TileCoder.build(self.coder_config)
        want = (self.scenario.n_agents, self.coder_config.n_rows, self.scenario.n_actions)
        if self.weights.shape != want or self.weights.dtype != np.float32:
            raise PolicyError(f"weights must be float32 of shape {want} (agents, tile rows, actions), "
                              f"got {self.weights.dtype} {self.weights.shape}")

    @property
    def n_agents(self) -> int:
        return self.scenario.n_agents

    # -- inference ---------------------------------------------------------------------
    def q_values(self, agent: int, features: np.ndarray) -> np.ndarray:
        """``Q_j(s, .)`` for agent ``agent`` at state ``features`` (18 numbers), float64."""
        rows = tile_rows(self.coder, features)
        w = self.weights[agent]
        q = np.zeros(w.shape[1])
        for r in rows:  # tiling order, as the kernel adds them
            q += w[r]
        return q

    def legal_mask(self, pos_m: np.ndarray) -> np.ndarray:
        """Actions that keep an agent at ``pos_m`` (area frame) inside the area."""
        sc = self.scenario
        new = np.asarray(pos_m, dtype=np.float64)[None, :] + sc.action_deltas_m
        return ((new[:, 0] >= 0.0) & (new[:, 0] <= sc.area_x_m)
                & (new[:, 1] >= 0.0) & (new[:, 1] <= sc.area_y_m))

    def greedy_action(self, agent: int, features: np.ndarray, legal: np.ndarray | None = None) -> int:
        """The lowest-index legal action of largest Q (the inference rule)."""
        f = np.asarray(features, dtype=np.float64)
        if f.shape != (N_FEATURES,) or not np.all(np.isfinite(f)):
            raise ValueError(f"features must be {N_FEATURES} finite numbers, got shape {f.shape}")
        if legal is None:
            legal = self.legal_mask(f[:2])
        q = np.where(legal, self.q_values(agent, f), -np.inf)
        return int(np.argmax(q))

    def act(self, agent: int, agents_m: np.ndarray, targets_m: np.ndarray, known: np.ndarray) -> int:
        """Greedy action of ``agent`` given every agent's position and the known targets."""
        feats = team_features(agents_m, np.reshape(targets_m, (-1, 2)), known, self.empty_distance_m)
        return self.greedy_action(agent, feats[agent])

    # -- file format ---------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "env_id": self.scenario.env_id,
            "scenario": self.scenario.to_dict(),
            "tile_coder": self.coder_config.to_dict(),
            "features": {"n_features": N_FEATURES, "empty_distance_m": self.empty_distance_m},
            "actions": list(self.scenario.action_names),
            "reward": self.reward,
            "train_config": self.train_config,
            "seed": self.seed,
            "commit": self.commit,
            "evaluation": self.evaluation,
            **({"extra": self.extra} if self.extra else {}),
        }


def _checksum(weights: np.ndarray, meta_wo_checksum: dict[str, Any]) -> str:
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(weights).tobytes())
    h.update(json.dumps(meta_wo_checksum, sort_keys=True).encode("utf-8"))
    return h.hexdigest()


def save_policy(policy: Policy, path: str | os.PathLike[str]) -> None:
    """Write ``policy`` to ``path`` (``.npz``) atomically."""
    meta = policy.metadata()
    meta["checksum"] = _checksum(policy.weights, meta)
    buf = io.BytesIO()
    np.savez_compressed(buf, weights=policy.weights,
                        meta=np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), dtype=np.uint8))
    atomic_write_bytes(path, buf.getvalue())


def load_policy(
    path: str | os.PathLike[str],
    expect_scenario: Scenario | None = None,
    expect_actions: tuple[str, ...] | None = None,
) -> Policy:
    """Read and check a policy file.

    Args:
        expect_scenario: if given, the policy's scenario must equal it field for field.
        expect_actions: if given, the policy's action list must equal it.

    Raises:
        PolicyError: for a missing, truncated, corrupted, future-version or mismatched file.
    """
    p = Path(path)
    where = f"policy file {p}"
    if not p.is_file():
        raise PolicyError(f"{where} does not exist (expected a .npz written by 'mav-sat train')")
    try:
        with np.load(p, allow_pickle=False) as z:
            names = set(z.files)
            missing = {"weights", "meta"} - names
            if missing:
                raise PolicyError(f"{where}: missing array(s) {sorted(missing)}; expected 'weights' and 'meta'")
            weights = z["weights"]
            meta_bytes = z["meta"]
    except PolicyError:
        raise
    except (zipfile.BadZipFile, OSError, EOFError, ValueError, KeyError) as exc:
        raise PolicyError(f"{where} is not a readable .npz (truncated or corrupted?): {exc}") from exc
    try:
        meta = json.loads(bytes(meta_bytes.astype(np.uint8)).decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, ValueError) as exc:
        raise PolicyError(f"{where}: metadata is not valid JSON (corrupted?): {exc}") from exc
    if not isinstance(meta, dict):
        raise PolicyError(f"{where}: metadata must be a JSON object")
    version = meta.get("format_version")
    if not isinstance(version, int):
        raise PolicyError(f"{where}: no integer format_version in the metadata")
    if version > FORMAT_VERSION:
        raise PolicyError(f"{where} has format version {version}, newer than this mav_sat reads "
                          f"({FORMAT_VERSION}); upgrade mav_sat")
    if version < 1:
        raise PolicyError(f"{where}: format_version {version} is not a valid version (expected 1..{FORMAT_VERSION})")
    missing_keys = [k for k in _REQUIRED_META if k not in meta]
    if missing_keys:
        raise PolicyError(f"{where}: metadata lacks {missing_keys}")
    stated = meta.pop("checksum")
    if _checksum(weights, meta) != stated:
        raise PolicyError(f"{where}: checksum mismatch: the weights or metadata were changed or "
                          f"corrupted after the file was written")
    if meta["env_id"] != ENV_ID:
        raise PolicyError(f"{where} was trained on environment {meta['env_id']!r}, but this code is {ENV_ID!r}")
    try:
        scenario = Scenario.from_dict(meta["scenario"])
        coder_cfg = TileCoderConfig.from_dict(meta["tile_coder"])
    except (TypeError, ValueError) as exc:
        raise PolicyError(f"{where}: invalid scenario or tile coder in metadata: {exc}") from exc
    if meta["actions"] != list(scenario.action_names):
        raise PolicyError(f"{where}: action list {meta['actions']} does not match its scenario's "
                          f"{list(scenario.action_names)}")
    if expect_scenario is not None and scenario != expect_scenario:
        diff = "; ".join(scenario.mismatch(expect_scenario))
        raise PolicyError(f"{where} was trained for another scenario (policy != expected: {diff})")
    if expect_actions is not None and tuple(meta["actions"]) != tuple(expect_actions):
        raise PolicyError(f"{where}: actions {meta['actions']} but expected {list(expect_actions)}")
    if meta["features"].get("n_features") != N_FEATURES:
        raise PolicyError(f"{where}: {meta['features'].get('n_features')} features, expected {N_FEATURES}")
    try:
        return Policy(
            scenario=scenario, coder_config=coder_cfg, weights=weights, reward=meta["reward"],
            empty_distance_m=float(meta["features"].get("empty_distance_m", 0.0)),
            train_config=meta["train_config"], seed=meta["seed"], commit=meta["commit"],
            evaluation=meta["evaluation"], extra=meta.get("extra", {}),
        )
    except PolicyError as exc:
        raise PolicyError(f"{where}: {exc}") from exc
