"""What both missions share (the fake's and real firmware's): faults, child processes stopped
by PID, reading the world's truth file, and the simulator / P1 part of a recording.

Imports: the standard library, numpy and ``mav_sat`` (never ``sitl``: it runs as a process).
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

from mav_sat._util.validate import requirement

#: The repository: the child processes run there (``python -m mav_sat.sitl``). Every path handed to
#: them is made absolute first, so relative paths mean the caller's working folder.
ROOT = Path(__file__).resolve().parents[4]


@dataclass(frozen=True)
class Faults:
    """Faults of a mission: range noise (m), loss, delay (ms), duplication and corruption of the
    links' datagrams, missed and false returns, and ``kill`` (agent, episode): the fake's
    controller killed and restarted (``mission.fake``). Each backend applies them to its links
    (``mission.runner.faults_world_fields``)."""

    noise_m: float = 0.0
    loss: float = 0.0
    delay_ms: float = 0.0
    dup: float = 0.0
    corrupt: float = 0.0
    dropout: float = 0.0
    false_rate: float = 0.0
    kill: tuple[int, int] | None = None


@dataclass(frozen=True)
class MissionTeam:
    """What every mission flies, whatever the backend: a team, its policy and its episodes, and
    the checks both backends share (their messages name the options of ``mav-sat mission``).

    Attributes:
        vehicles: number of vehicles N (the policy's team size).
        policy: policy file.
        episodes: number of episodes sampled from ``seed`` (or None with ``episodes_file``).
        seed: seed of the sampled episodes.
        episodes_file: episodes file instead.
    """

    vehicles: int
    policy: str
    episodes: int | None = 5
    seed: int | None = 12345
    episodes_file: str | None = None

    @property
    def speed(self) -> float:
        """Simulated seconds per wall second (each backend's own field)."""
        raise NotImplementedError

    def __post_init__(self) -> None:
        need = requirement()
        need(self.vehicles >= 1, f"--vehicles must be >= 1, got {self.vehicles}")
        need(self.episodes is None or self.episodes >= 1, f"--episodes must be >= 1, got {self.episodes}")
        need(self.speed > 0 and math.isfinite(self.speed), f"--speedup must be > 0, got {self.speed}")


def parse_faults(text: str) -> Faults:
    """``noise=0.5,loss=0.2,delay_ms=100,kill=1@2`` -> :class:`Faults` (ValueError if bad)."""
    names = {"noise": "noise_m", "loss": "loss", "delay_ms": "delay_ms", "dup": "dup", "corrupt": "corrupt",
             "dropout": "dropout", "false": "false_rate"}
    kw: dict[str, Any] = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        key, _, val = item.partition("=")
        if key == "kill":
            a, _, e = val.partition("@")
            try:
                kw["kill"] = (int(a), int(e))
            except ValueError:
                raise ValueError(f"--faults kill must be AGENT@EPISODE, got {val!r}") from None
            continue
        if key not in names:
            raise ValueError(f"--faults: unknown key {key!r}; known: {sorted(names) + ['kill']}")
        try:
            v = float(val)
        except ValueError:
            raise ValueError(f"--faults {key} needs a number, got {val!r}") from None
        if not math.isfinite(v) or v < 0 or (key in ("loss", "dup", "corrupt", "dropout", "false") and v > 1):
            raise ValueError(f"--faults {key}={val}: out of range")
        kw[names[key]] = v
    return Faults(**kw)


class _Proc:
    """A child process we started, stopped by its own PID (``prefix``: e.g. ``nsenter ... --``,
    which execs the command, so the PID stays the command's)."""

    def __init__(self, name: str, cmd: list[str], out_path: Path, err_path: Path,
                 prefix: list[str] | None = None) -> None:
        self.name = name
        self.cmd = cmd
        self.out_path = out_path
        self._out: IO[str] = open(out_path, "w")
        self._err: IO[str] = open(err_path, "a")
        self.proc = subprocess.Popen([*(prefix or []), *cmd], cwd=ROOT, stdout=self._out, stderr=self._err,
                                     text=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
        if self.proc.poll() is None:
            try:
                os.kill(self.proc.pid, sig)
            except ProcessLookupError:
                pass
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.kill(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        self._out.close()
        self._err.close()
        return int(self.proc.returncode)

    def last_json(self) -> dict[str, Any] | None:
        try:
            lines = [ln for ln in self.out_path.read_text().splitlines() if ln.startswith("{")]
        except OSError:
            return None
        try:
            return json.loads(lines[-1]) if lines else None
        except json.JSONDecodeError:
            return None


def _truth_episodes(path: Path) -> list[dict[str, Any]]:
    out = []
    try:
        with open(path) as fh:
            for line in fh:
                if line.startswith('{"type":"episode"'):
                    try:
                        out.append(json.loads(line))
                    except json.JSONDecodeError:
                        pass
    except OSError:
        pass
    return out


def _truth_started(path: Path) -> bool:
    """Whether the sitl has written its truth header (it does so as its loop starts)."""
    try:
        with open(path, "rb") as fh:
            return fh.readline().endswith(b"\n")
    except OSError:
        return False


def _truth_current_episode(path: Path) -> tuple[int, int] | None:
    """(episode, step) of the last scored step in the truth file, or None."""
    last = None
    try:
        with open(path, "rb") as fh:
            fh.seek(max(0, os.path.getsize(path) - 4096))
            for line in fh.read().decode("utf-8", "replace").splitlines():
                if line.startswith('{"type":"step"'):
                    last = line
    except OSError:
        return None
    if last is None:
        return None
    try:
        d = json.loads(last)
    except json.JSONDecodeError:
        return None
    return int(d["episode"]), int(d["step"])


def _record_sim_and_p1(cfg: Any, policy: Any, episodes: Any, truth: Path, part: Path, rid: str,
                       truth_label: str = "sitl truth") -> None:
    """The simulator's and P1's runs of the same episodes, as one more part of the recording,
    with the recording's only layout (flight, simulator and P1 side by side)."""
    from mav_sat.viz import RecordingOptions, record_greedy_episodes, record_optimal_episodes, start

    def fmt(values: Any) -> str:
        return ", ".join(f"{float(x):g}" for x in values)

    rec = start(RecordingOptions(save_path=part, recording_id=rid))
    if rec is None:
        return
    with rec:
        f_sim = record_greedy_episodes(rec, policy, episodes, blueprint=False)
        res = record_optimal_episodes(rec, policy.scenario, episodes, blueprint=False)
        f_fly = [d["F"] for d in _truth_episodes(truth)]
        n, reward = cfg.vehicles, policy.reward
        rec.send_blueprint(["", "sim", "p1"], q_label="", titles={
            "": f"flight: {truth_label} + {n} controllers' tracks and Q-values, F = {fmt(f_fly)}",
            "sim": f"simulator: greedy N={n} {reward} policy, F = {fmt(f_sim)}",
            "p1": f"P1: optimum, known trajectories, F = {fmt(res.per_episode_f)}"})
