"""CPU seconds and peak memory of every process a command starts (e.g. ``mav-sat demo``), for
the companion-hardware figure of docs/deploy.md.

    python tools/companion_cpu.py -- mav-sat demo --seeded 2 --speedup 1 --no-record

Polls the command's process tree with psutil (user + system CPU time, resident memory) every
``--every-s`` until the command exits, then prints one line per process. A process's last
interval before it exits is not seen, so its CPU time is low by at most ``--every-s``.
Divide a controller's CPU seconds by the sitl's simulated seconds (its JSON summary's
``sim_time_s``) for CPU per simulated second.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import time


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--every-s", type=float, default=0.2, help="polling period in seconds (default: 0.2)")
    ap.add_argument("command", nargs=argparse.REMAINDER, help="the command to measure, after --")
    args = ap.parse_args(argv)
    cmd = args.command[1:] if args.command[:1] == ["--"] else args.command
    if not cmd:
        ap.error("give the command to measure after --")
    try:
        import psutil
    except ImportError:
        ap.error("needs psutil: pip install psutil")
    print(f"load average at start {os.getloadavg()}", flush=True)
    proc = subprocess.Popen(cmd)
    root = psutil.Process(proc.pid)
    seen: dict[int, tuple[str, float, int]] = {}
    while proc.poll() is None:
        try:
            tree = [root, *root.children(recursive=True)]
        except psutil.NoSuchProcess:
            break
        for p in tree:
            try:
                with p.oneshot():
                    cpu = p.cpu_times()
                    rss = max(seen.get(p.pid, ("", 0.0, 0))[2], p.memory_info().rss)
                    seen[p.pid] = (" ".join(p.cmdline())[:150], cpu.user + cpu.system, rss)
            except psutil.Error:
                pass
        time.sleep(args.every_s)
    print(f"exit {proc.returncode}; load average at end {os.getloadavg()}")
    for pid, (cmdline, cpu_s, rss) in sorted(seen.items()):
        print(f"{pid:>8} {cpu_s:8.2f} s CPU {rss / 2**20:7.1f} MiB peak RSS  {cmdline}")
    return proc.returncode

