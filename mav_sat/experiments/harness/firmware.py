"""Real flight stacks (PX4 SIH, ArduCopter SITL): find them, start instances in a private namespace.

Where the firmware is found (first match wins), see :func:`find_firmware`:

* PX4 SIH: ``PX4_SIH_DIR`` = a folder with ``bin/px4`` and ``etc/`` (a PX4 build folder
  ``build/px4_sitl_sih`` is one); ArduCopter: ``ARDUCOPTER_BIN`` (the ``arducopter`` binary of
  ``./waf copter``) and ``ARDUCOPTER_DEFAULTS`` (a ``.parm`` file, e.g.
  ``Tools/autotest/default_params/copter.parm``);
* else ``shared/autopilots/{px4-sih,arducopter}`` beside the repository (or beside one of its
  parent folders, so a git worktree under ``wt/`` finds it too);
* else nothing, with a one-line reason that points to ``docs/real-autopilots.md``.

:class:`FirmwareInstance` runs one autopilot inside a :class:`~mav_sat.experiments.harness.netns.NetNamespace`
in a fresh work folder (parameters at defaults), exposes its MAVLink URLs (valid inside that
namespace), and :meth:`~FirmwareInstance.stop` stops it by PID (process group) with a bounded
wait and deletes the work folder. Instance ``i`` has sysid ``i + 1`` on both stacks.

PX4 keeps ``/tmp/px4_lock-i`` and ``/tmp/px4-sock-i`` outside any network namespace: two PX4s
with the same instance number cannot run at once, so parallel runs take distinct numbers (the
tests use :data:`TEST_INSTANCES`, away from a developer's instance 0).

Imports: the standard library and :mod:`mav_sat.experiments.harness.netns` only (no pymavlink).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

from mav_sat.experiments.harness.netns import NetNamespace, stop_process
from mav_sat.sitl.config import STACKS, Stack

__all__ = ["KINDS", "TEST_INSTANCES", "ArduCopterFirmware", "FirmwareInstance", "Px4SihFirmware",
           "find_firmware"]

#: The stacks this module knows, as named on the command line (``mav-sat mission --firmware px4-sih|arducopter``).
#: The real firmware this module starts.
KINDS: tuple[Stack, ...] = STACKS
#: Instance numbers the tests use (PX4's lock files are per number, shared by every namespace).
TEST_INSTANCES: tuple[int, ...] = (5, 6, 7, 8, 9)
DOCS = "docs/real-autopilots.md"

REPO_ROOT = Path(__file__).resolve().parents[3]


@dataclass(frozen=True)
class Px4SihFirmware:
    """A PX4 SITL build with the SIH simulator: ``root/bin/px4`` and ``root/etc/``."""

    root: Path
    kind: Stack = "px4-sih"

    def argv_env(self, instance: int, workdir: Path, speedup: float, params: Mapping[str, float | int],
                 home: tuple[float, float, float] | None) -> tuple[list[str], dict[str, str], Path]:
        """The command, its environment and its working directory (the steps of ``run.sh``)."""
        bindir = workdir / "bin"
        rootfs = workdir / "rootfs"
        bindir.mkdir(parents=True, exist_ok=True)
        rootfs.mkdir(parents=True, exist_ok=True)
        src = self.root / "bin"
        shutil.copy2(src / "px4", bindir / "px4")  # px4 finds its command aliases beside itself
        os.chmod(bindir / "px4", 0o755)
        if (src / "px4-alias.sh").exists():
            shutil.copy2(src / "px4-alias.sh", bindir / "px4-alias.sh")
        for name in _px4_commands(src):
            link = bindir / f"px4-{name}"
            if not link.exists():
                link.symlink_to("px4")
        env = {"PX4_SIM_MODEL": os.environ.get("PX4_SIM_MODEL", "sihsim_quadx"), "PX4_SIMULATOR": "sihsim",
               "HEADLESS": "1", "PX4_SIM_SPEED_FACTOR": _num(speedup)}
        if home is not None:
            env.update(PX4_HOME_LAT=_num(home[0]), PX4_HOME_LON=_num(home[1]), PX4_HOME_ALT=_num(home[2]))
        env.update({f"PX4_PARAM_{k}": _num(v) for k, v in params.items()})
        etc = self.root / "etc"
        if instance > 9:  # PX4's start script sends every instance above 9 to 14549: each its own port
            etc = workdir / "etc"
            if not etc.exists():
                shutil.copytree(self.root / "etc", etc, symlinks=True)
            rc = etc / "init.d-posix" / "px4-rc.mavlink"
            rc.write_text("".join(ln for ln in rc.read_text().splitlines(keepends=True)
                                  if "udp_offboard_port_remote=14549" not in ln))
        return [str(bindir / "px4"), "-d", "-i", str(instance), str(etc)], env, rootfs

    @staticmethod
    def companion_url(instance: int) -> str:
        """The offboard/API link: PX4 sends to UDP 14540 + i (and listens on 14580 + i). Above
        instance 9 PX4's own start script (``etc/init.d-posix/px4-rc.mavlink``) would send every
        instance to 14549; :meth:`argv_env` starts those from a copy of ``etc`` without that line,
        so a team on instances 11..39 or 51..58 has a port each (10 would be the ground station's 14550,
        and instance i + 40 the port 14580 + i instance i listens on)."""
        return f"udpin:0.0.0.0:{14540 + instance}"

    @staticmethod
    def gcs_url(instance: int) -> str:
        """The ground-station link: PX4 sends to UDP 14550 (every instance), listens on 18570 + i."""
        return "udpin:0.0.0.0:14550"


@dataclass(frozen=True)
class ArduCopterFirmware:
    """An ArduCopter SITL binary (built-in physics) and its defaults file."""

    binary: Path
    defaults: Path
    kind: Stack = "arducopter"

    def argv_env(self, instance: int, workdir: Path, speedup: float, params: Mapping[str, float | int],
                 home: tuple[float, float, float] | None) -> tuple[list[str], dict[str, str], Path]:
        """The command (``-w``: parameters wiped at start), its environment and working directory."""
        defaults = [str(self.defaults)]
        if params:
            extra = workdir / "extra.parm"
            extra.write_text("".join(f"{k} {_num(v)}\n" for k, v in params.items()))
            defaults.append(str(extra))
        lat, lon, alt = home if home is not None else (-35.363261, 149.165230, 584.0)
        argv = [str(self.binary), "--model", "+", "--speedup", _num(speedup), "-I", str(instance),
                "--sysid", str(instance + 1), "-w", "--home", f"{_num(lat)},{_num(lon)},{_num(alt)},353",
                "--defaults", ",".join(defaults)]
        return argv, {}, workdir

    @staticmethod
    def companion_url(instance: int) -> str:
        """SERIAL0: a TCP server on 5760 + 10 i (it waits for this client before it boots on)."""
        return f"tcp:127.0.0.1:{5760 + 10 * instance}"

    @staticmethod
    def gcs_url(instance: int) -> str:
        """SERIAL1: another TCP server, on 5762 + 10 i."""
        return f"tcp:127.0.0.1:{5762 + 10 * instance}"


Firmware = Px4SihFirmware | ArduCopterFirmware


def _num(v: float | int) -> str:
    return repr(v) if isinstance(v, float) and not float(v).is_integer() else str(int(v))


def _px4_commands(bindir: Path) -> list[str]:
    listing = bindir / "commands.txt"  # the shared copy lists them; a build folder has px4-* links
    if listing.exists():
        return [c.strip() for c in listing.read_text().split() if c.strip()]
    return [p.name[len("px4-"):] for p in bindir.glob("px4-*") if p.name != "px4-alias.sh"]


def _shared_dirs(repo_root: Path) -> list[Path]:
    return [d / "shared" / "autopilots" for d in [repo_root.parent, *list(repo_root.parents)[1:3]]]


def find_firmware(kind: str, environ: Mapping[str, str] | None = None,
                  repo_root: Path | None = None) -> tuple[Firmware | None, str]:
    """``(firmware, "")`` if ``kind`` (``px4-sih`` or ``arducopter``) is found, else ``(None, reason)``.

    ``environ`` defaults to ``os.environ`` (read at call time); ``repo_root`` to this checkout.
    A variable that is set but points at the wrong thing is a reason too (never silently ignored).
    """
    env = os.environ if environ is None else environ
    root = REPO_ROOT if repo_root is None else repo_root
    how = f"see {DOCS} to build it"
    if kind == "px4-sih":
        if env.get("PX4_SIH_DIR"):
            d = Path(env["PX4_SIH_DIR"])
            if (d / "bin" / "px4").is_file() and (d / "etc").is_dir():
                return Px4SihFirmware(d), ""
            return None, f"PX4_SIH_DIR={d} has no bin/px4 and etc/ ({how})"
        for shared in _shared_dirs(root):
            d = shared / "px4-sih"
            if (d / "bin" / "px4").is_file() and (d / "etc").is_dir():
                return Px4SihFirmware(d), ""
        return None, f"PX4 SIH not found: set PX4_SIH_DIR to a folder with bin/px4 and etc/ ({how})"
    if kind == "arducopter":
        if env.get("ARDUCOPTER_BIN") or env.get("ARDUCOPTER_DEFAULTS"):
            b, p = Path(env.get("ARDUCOPTER_BIN", "")), Path(env.get("ARDUCOPTER_DEFAULTS", ""))
            if b.is_file() and os.access(b, os.X_OK) and p.is_file():
                return ArduCopterFirmware(b, p), ""
            return None, (f"ARDUCOPTER_BIN={b or '(unset)'} / ARDUCOPTER_DEFAULTS={p or '(unset)'}: need an "
                          f"executable arducopter and a .parm file ({how})")
        for shared in _shared_dirs(root):
            b, p = shared / "arducopter" / "arducopter", shared / "arducopter" / "copter.parm"
            if b.is_file() and p.is_file():
                return ArduCopterFirmware(b, p), ""
        return None, f"ArduCopter SITL not found: set ARDUCOPTER_BIN and ARDUCOPTER_DEFAULTS ({how})"
    raise ValueError(f"unknown autopilot {kind!r}; expected one of {', '.join(KINDS)}")


@dataclass
class FirmwareInstance:
    """One running autopilot inside ``netns``; ``stop()`` (or ``with``) ends it and deletes its work folder.

    Attributes:
        firmware: what to run (:func:`find_firmware`).
        netns: the namespace it runs in; its clients join the same one.
        instance: instance number i (sysid i + 1, ports as in the README of the firmware).
        speedup: simulation speed-up (PX4_SIM_SPEED_FACTOR / --speedup); 1 is real time.
        params: parameters set at start (PX4: PX4_PARAM_NAME; ArduCopter: an extra defaults file).
        home: (lat_deg, lon_deg, alt_m AMSL), or None for the firmware's default home.
        workdir: the instance's work folder (made fresh under the system temp folder if None).
        sysid_override: MAVLink system id, if not instance + 1 (PX4: MAV_SYS_ID; ArduCopter:
            --sysid), e.g. 1 (both stacks' default on a real vehicle) on a test instance number.
    """

    firmware: Firmware
    netns: NetNamespace
    instance: int
    speedup: float = 1.0
    params: Mapping[str, float | int] = field(default_factory=dict)
    home: tuple[float, float, float] | None = None
    workdir: Path | None = None
    sysid_override: int | None = None
    proc: subprocess.Popen[Any] | None = field(default=None, init=False)
    _log: IO[bytes] | None = field(default=None, init=False, repr=False)
    _own_workdir: bool = field(default=False, init=False, repr=False)

    @property
    def kind(self) -> str:
        return self.firmware.kind

    @property
    def sysid(self) -> int:
        return self.instance + 1 if self.sysid_override is None else self.sysid_override

    @property
    def companion_url(self) -> str:
        """pymavlink URL of the companion/API link (inside the namespace)."""
        return self.firmware.companion_url(self.instance)

    @property
    def gcs_url(self) -> str:
        """pymavlink URL of the ground-station link (inside the namespace)."""
        return self.firmware.gcs_url(self.instance)

    @property
    def log_path(self) -> Path:
        if self.workdir is None:
            raise RuntimeError("instance not started")
        return self.workdir / "autopilot.log"

    def start(self) -> FirmwareInstance:
        """Start the autopilot (returns at once; clients wait for its HEARTBEAT, bounded)."""
        if self.proc is not None:
            raise RuntimeError(f"{self.kind} instance {self.instance} already started")
        if self.workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix=f"mav_sat_{self.kind}_{self.instance}_"))
            self._own_workdir = True
        else:
            self.workdir.mkdir(parents=True, exist_ok=True)
        params = dict(self.params)
        if self.sysid_override is not None and self.kind == "px4-sih":
            params["MAV_SYS_ID"] = self.sysid_override
        argv, env, cwd = self.firmware.argv_env(self.instance, self.workdir, self.speedup, params, self.home)
        if self.sysid_override is not None and self.kind == "arducopter":
            argv[argv.index("--sysid") + 1] = str(self.sysid_override)
        self._log = open(self.log_path, "wb")  # noqa: SIM115 -- closed in stop()
        self.proc = self.netns.popen(argv, cwd=cwd, env={**os.environ, **env}, stdout=self._log,
                                     stderr=subprocess.STDOUT)
        return self

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def log_tail(self, n_bytes: int = 2000) -> str:
        """The end of the autopilot's console output (for error messages)."""
        try:
            data = self.log_path.read_bytes()
        except (OSError, RuntimeError):
            return ""
        return data[-n_bytes:].decode(errors="replace")

    def stop(self, timeout_s: float = 10.0, keep_workdir: bool = False) -> int | None:
        """SIGTERM its process group, SIGKILL after ``timeout_s``; delete the work folder. Returns the exit code."""
        code = None
        if self.proc is not None:
            code = stop_process(self.proc, timeout_s)
        if self._log is not None:
            self._log.close()
            self._log = None
        if self.workdir is not None and not keep_workdir:
            shutil.rmtree(self.workdir, ignore_errors=True)
        return code

    def __enter__(self) -> FirmwareInstance:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
