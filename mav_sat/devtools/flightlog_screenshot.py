"""Screenshot a recording in a headless rerun viewer at one step (docs/flight-logs.md's pictures).

    python tools/flightlog_screenshot.py FLIGHT.rrd SHOT.png --step 45 [--port 29135] [--size 1800x1100]

Starts ``rerun FILE --headless`` on loopback, sets the ``step`` timeline's cursor through
``rerun.experimental.ViewerClient``, saves the whole viewer as a PNG and stops the viewer's process
group (the wrapper and the viewer it starts).
Every wait is bounded. Needs a Vulkan driver (Mesa's lavapipe does; /work/shared/NOTES.md).
"""

from __future__ import annotations

import argparse
import subprocess
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("recording", help="the .rrd recording to show")
    p.add_argument("png", help="the screenshot to write (.png)")
    p.add_argument("--step", type=int, required=True, help="the decision step the viewer shows")
    p.add_argument("--port", type=int, default=29135, help="loopback TCP port of the viewer's web server")
    p.add_argument("--size", default="1800x1100", help="window size WIDTHxHEIGHT in pixels")
    p.add_argument("--timeout-s", type=float, default=60.0, help="give up when the viewer has not drawn by then")
    a = p.parse_args(argv)
    import rerun.experimental as rx

    from mav_sat.experiments.harness.netns import stop_process
    from mav_sat.viz import rerun_executable

    # its own session: the rerun wrapper starts the viewer as a child, and both are stopped as a group
    viewer = subprocess.Popen([rerun_executable(), a.recording, "--headless", "--bind", "127.0.0.1", "--port",
                               str(a.port), "--window-size", a.size, "--hide-welcome-screen"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + a.timeout_s
        client = None
        while client is None:
            try:
                client = rx.ViewerClient.connect(f"rerun+http://127.0.0.1:{a.port}/proxy")
            except Exception:  # noqa: BLE001 -- not listening yet
                if time.monotonic() > deadline or viewer.poll() is not None:
                    raise TimeoutError(f"no rerun viewer on port {a.port} within {a.timeout_s} s") from None
                time.sleep(0.5)
        time.sleep(3.0)  # the file loads
        client.set_time("step", sequence=a.step, play_state="paused")
        time.sleep(3.0)  # a few frames at the new time
        Path(a.png).parent.mkdir(parents=True, exist_ok=True)
        client.save_screenshot(a.png)
        return 0
    finally:
        stop_process(viewer, 10.0)

