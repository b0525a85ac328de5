"""Make the checked-in flight-log samples (tests/data/flightlog/): a short flight on each real stack.

    MAV_SAT_FIRMWARE_INSTANCES=35 python tools/make_flightlog_samples.py [--out tests/data/flightlog] [--steps 6]

Each stack flies ``mav-sat fly --start now --steps K`` (mav_sat.flightlog.samples.fly_sample) with a
recording; the autopilot's log is trimmed (trim_ulog / trim_dataflash) to ``<stack>/uav_0.ulg|.bin``
beside ``<stack>/uav_0.rrd``. Needs root (a network namespace) and the firmware (docs/real-autopilots.md).
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    from mav_sat.flightlog.samples import fly_sample, trim_dataflash, trim_ulog

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", type=Path, default=Path("tests/data/flightlog"), help="folder the samples go to")
    p.add_argument("--steps", type=int, default=6, help="decisions the sample flight flies")
    p.add_argument("--stacks", default="px4-sih,arducopter",
                   help="comma-separated firmware to fly: px4-sih, arducopter")
    a = p.parse_args(argv)
    instance = int(os.environ.get("MAV_SAT_FIRMWARE_INSTANCES", "5").split(",")[0])
    for stack in a.stacks.split(","):
        with tempfile.TemporaryDirectory(prefix=f"flightlog_{stack}_") as tmp:
            s = fly_sample(stack, Path(tmp), instance, steps=a.steps)
            dest = a.out / stack
            dest.mkdir(parents=True, exist_ok=True)
            shutil.copy2(s.recording, dest / "uav_0.rrd")
            trim = trim_ulog if stack == "px4-sih" else trim_dataflash
            out = trim(s.log, dest / f"uav_0{s.log.suffix}")
            print(f"{stack}: fly exit {s.fly_exit_code}, {s.wall_s:.0f} s wall; log {s.log.stat().st_size} B -> "
                  f"{out} {out.stat().st_size} B; recording {(dest / 'uav_0.rrd').stat().st_size} B")
    return 0

