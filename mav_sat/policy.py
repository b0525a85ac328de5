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
import math
import os
import struct
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mav_sat._util.fileio import atomic_write_bytes
from mav_sat.errors import UserError
from mav_sat.learning.features import FEATURE_SETS, N_FEATURES, feature_set_name, team_features
from mav_sat.learning.rewards import REWARDS
from mav_sat.learning.scenario import ENV_ID, Scenario
from mav_sat.learning.tiles import TileCoder, TileCoderConfig, tile_rows

FORMAT_VERSION = 1
_REQUIRED_META = ("format_version", "env_id", "scenario", "tile_coder", "features", "actions",
                  "reward", "train_config", "seed", "commit", "evaluation", "checksum")


class PolicyError(UserError, ValueError):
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

    @property
    def n_features(self) -> int:
        """Numbers in this policy's state: 18 (the paper's) or 19 (``paper+step``)."""
        return self.coder_config.n_features

    @property
    def uses_step(self) -> bool:
        """The state has the step feature: a decision needs the step index of its state."""
        return self.n_features > N_FEATURES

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
        if f.shape != (self.n_features,) or not np.all(np.isfinite(f)):
            raise ValueError(f"features must be {self.n_features} finite numbers, got shape {f.shape}")
        if legal is None:
            legal = self.legal_mask(f[:2])
        q = np.where(legal, self.q_values(agent, f), -np.inf)
        return int(np.argmax(q))

    def act(self, agent: int, agents_m: np.ndarray, targets_m: np.ndarray, known: np.ndarray,
            step: int | None = None) -> int:
        """Greedy action of ``agent`` given every agent's position and the known targets (and,
        for a policy with the step feature, the step index ``step`` of the state)."""
        if self.uses_step and step is None:
            raise ValueError("this policy's state has the step feature (paper+step): give the step index")
        feats = team_features(agents_m, np.reshape(targets_m, (-1, 2)), known, self.empty_distance_m,
                              step=step if self.uses_step else None)
        return self.greedy_action(agent, feats[agent])

    # -- file format ---------------------------------------------------------------------
    def metadata(self) -> dict[str, Any]:
        return {
            "format_version": FORMAT_VERSION,
            "env_id": self.scenario.env_id,
            "scenario": self.scenario.to_dict(),
            "tile_coder": self.coder_config.to_dict(),
            # the paper's feature set keeps its exact metadata; another one names itself
            "features": {"n_features": self.n_features, "empty_distance_m": self.empty_distance_m,
                         **({"set": feature_set_name(self.n_features)} if self.uses_step else {})},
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
        PolicyError: for every file that cannot be used (missing, empty, truncated, corrupted
            anywhere, unknown or pickled members, future version, mismatched, non-finite
            weights, metadata of the wrong shape), with a one-line message; never another
            exception for what the file holds.
    """
    p = Path(path)
    where = f"policy file {p}"
    if not p.is_file():
        raise PolicyError(f"{where} does not exist (expected a .npz written by 'mav-sat train')")
    arrays = _read_members(p, where)
    weights = arrays["weights"]
    meta = _read_meta(arrays["meta"], weights, where)
    if meta["env_id"] != ENV_ID:
        raise PolicyError(f"{where} was trained on environment {meta['env_id']!r}, but this code is {ENV_ID!r}")
    try:
        scenario = Scenario.from_dict(meta["scenario"])
        coder_cfg = TileCoderConfig.from_dict(meta["tile_coder"])
        action_names = list(scenario.action_names)
    except (TypeError, ValueError, KeyError, IndexError, OverflowError) as exc:
        raise PolicyError(f"{where}: invalid scenario or tile coder in metadata: {_short(exc)}") from exc
    if meta["actions"] != action_names:
        raise PolicyError(f"{where}: action list {meta['actions']} does not match its scenario's {action_names}")
    if expect_scenario is not None and scenario != expect_scenario:
        diff = "; ".join(scenario.mismatch(expect_scenario))
        raise PolicyError(f"{where} was trained for another scenario (policy != expected: {diff})")
    if expect_actions is not None and tuple(meta["actions"]) != tuple(expect_actions):
        raise PolicyError(f"{where}: actions {meta['actions']} but expected {list(expect_actions)}")
    feature_set = meta["features"].get("set", "paper")
    if not isinstance(feature_set, str) or feature_set not in FEATURE_SETS:
        raise PolicyError(f"{where}: feature set {feature_set!r} is not one this code knows ({list(FEATURE_SETS)})")
    if meta["features"]["n_features"] != FEATURE_SETS[feature_set] or FEATURE_SETS[feature_set] != coder_cfg.n_features:
        raise PolicyError(f"{where}: {meta['features']['n_features']} features, expected {coder_cfg.n_features} "
                          f"(feature set {feature_set!r}, tile coder step_width {coder_cfg.step_width})")
    if not np.all(np.isfinite(weights)):
        bad = int(np.count_nonzero(~np.isfinite(weights)))
        raise PolicyError(f"{where}: {bad} weight(s) are NaN or infinite; a usable policy has finite weights")
    try:
        return Policy(
            scenario=scenario, coder_config=coder_cfg, weights=weights, reward=meta["reward"],
            empty_distance_m=float(meta["features"].get("empty_distance_m", 0.0)),
            train_config=meta["train_config"], seed=meta["seed"], commit=meta["commit"],
            evaluation=meta["evaluation"], extra=meta.get("extra", {}),
        )
    except PolicyError as exc:
        raise PolicyError(f"{where}: {exc}") from exc


def _read_meta(meta_bytes: np.ndarray, weights: np.ndarray, where: str) -> dict[str, Any]:
    """The policy file's metadata, checked: JSON object, format version, required keys, the
    checksum over weights and metadata (popped from the result), and the value types."""
    try:
        meta = json.loads(meta_bytes.tobytes().decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise PolicyError(f"{where}: metadata is not valid JSON (corrupted?): {_short(exc)}") from exc
    if not isinstance(meta, dict):
        raise PolicyError(f"{where}: metadata must be a JSON object, got {type(meta).__name__}")
    version = meta.get("format_version")
    if not isinstance(version, int) or isinstance(version, bool):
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
    if not isinstance(stated, str) or _checksum(weights, meta) != stated:
        raise PolicyError(f"{where}: checksum mismatch: the weights or metadata were changed or "
                          f"corrupted after the file was written")
    _check_meta_types(meta, where)
    return meta


#: The members of a policy file and the dtype each must have; any other member is refused.
_MEMBERS: dict[str, np.dtype[Any]] = {"weights.npy": np.dtype(np.float32), "meta.npy": np.dtype(np.uint8)}
#: Largest member (uncompressed bytes) a policy file may hold; shipped ones are < 20 MB.
MAX_MEMBER_BYTES = 1 << 30
#: What reading a damaged zip or .npy can raise (zipfile, zlib, numpy's header parser).
_READ_ERRORS = (zipfile.BadZipFile, zipfile.LargeZipFile, zlib.error, OSError, EOFError, ValueError,
                KeyError, NotImplementedError, RuntimeError, SyntaxError, TypeError, OverflowError,
                struct.error, MemoryError)


def _read_members(p: Path, where: str) -> dict[str, np.ndarray]:
    """The two arrays of a policy file, read without ever unpickling and checked for kind.

    The zip's member list is checked before anything is decompressed (exactly
    ``weights.npy`` and ``meta.npy``: a data file that carries anything else, a pickle
    above all, is refused unread), then each member's ``.npy`` header (dtype, C order,
    and the data size the shape implies) before its data is used.
    """
    try:
        with zipfile.ZipFile(p) as zf:
            infos = zf.infolist()
            names = [i.filename for i in infos]
            unknown = sorted(set(names) - set(_MEMBERS))
            if unknown:
                raise PolicyError(f"{where}: unknown member(s) {unknown}; a policy file holds only "
                                  f"'weights' and 'meta' (refused unread)")
            if len(names) != len(set(names)):
                raise PolicyError(f"{where}: repeated member(s) in the zip; corrupted or tampered with")
            missing = sorted(m[:-4] for m in set(_MEMBERS) - set(names))
            if missing:
                raise PolicyError(f"{where}: missing array(s) {missing}; expected 'weights' and 'meta'")
            out: dict[str, np.ndarray] = {}
            for info in infos:
                if info.file_size > MAX_MEMBER_BYTES:
                    raise PolicyError(f"{where}: member {info.filename} claims {info.file_size} bytes, "
                                      f"more than a policy holds ({MAX_MEMBER_BYTES})")
                out[info.filename[:-4]] = _parse_npy(zf.read(info), info.filename, where)
    except PolicyError:
        raise
    except _READ_ERRORS as exc:
        raise PolicyError(f"{where} is not a readable .npz (truncated or corrupted?): "
                          f"{type(exc).__name__}: {_short(exc)}") from exc
    return out


def _parse_npy(data: bytes, name: str, where: str) -> np.ndarray:
    """A ``.npy`` member's array; its dtype must be the expected one (never an object)."""
    fp = io.BytesIO(data)
    version = np.lib.format.read_magic(fp)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fp)
    elif version == (2, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fp)
    else:
        raise PolicyError(f"{where}: member {name} has .npy version {version}, expected 1.0 or 2.0")
    want = _MEMBERS[name]
    if dtype.hasobject:
        raise PolicyError(f"{where}: member {name} holds Python objects (a pickle); refused unread")
    if dtype != want or fortran:
        raise PolicyError(f"{where}: member {name} must be a C-ordered {want} array, got "
                          f"{dtype}{' (Fortran order)' if fortran else ''}")
    count = math.prod(shape)
    body = data[fp.tell():]
    if len(body) != count * want.itemsize:
        raise PolicyError(f"{where}: member {name} holds {len(body)} data bytes, its header says "
                          f"{count * want.itemsize} (shape {shape})")
    return np.frombuffer(body, dtype=want).reshape(shape).copy()


def _check_meta_types(meta: dict[str, Any], where: str) -> None:
    """Each metadata part has the JSON type the format defines (a checksummed file from a
    foreign writer can still have them wrong)."""
    def need(cond: bool, what: str) -> None:
        if not cond:
            raise PolicyError(f"{where}: metadata {what}")

    for key in ("scenario", "tile_coder", "features", "train_config", "evaluation"):
        need(isinstance(meta[key], dict), f"{key} must be a JSON object, got {type(meta[key]).__name__}")
    for key in ("env_id", "commit", "reward"):
        need(isinstance(meta[key], str), f"{key} must be a string, got {type(meta[key]).__name__}")
    need(meta["reward"] in REWARDS, f"reward must be one of {REWARDS}, got {meta['reward']!r}")
    need(isinstance(meta["actions"], list) and all(isinstance(a, str) for a in meta["actions"]),
         "actions must be a list of action names")
    need(meta["seed"] is None or (isinstance(meta["seed"], int) and not isinstance(meta["seed"], bool)),
         f"seed must be an integer or null, got {meta['seed']!r}")
    need(isinstance(meta.get("extra", {}), dict), "extra must be a JSON object")
    feats = meta["features"]
    n = feats.get("n_features")
    need(isinstance(n, int) and not isinstance(n, bool), f"features.n_features must be an integer, got {n!r}")
    e = feats.get("empty_distance_m", 0.0)
    need(isinstance(e, (int, float)) and not isinstance(e, bool) and math.isfinite(e),
         f"features.empty_distance_m must be a finite number (m), got {e!r}")


def _short(exc: BaseException) -> str:
    """An exception's message on one line, at most 200 characters."""
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 200 else text[:197] + "..."
