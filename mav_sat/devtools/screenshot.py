"""Reproduce docs/flight.png: the paper's Fig. 3 episode in the rerun viewer.

Records the Fig. 3 episode (simulator, shipped N=4 D policy, and P1 beside it) into an .rrd,
starts the rerun viewer headless on 127.0.0.1 (Mesa's software Vulkan, no display needed),
waits (bounded) until the recording is loaded, sets the time cursor near the end of the
episode, saves a screenshot, stops the viewer by its PID, and shrinks the PNG with Pillow
(palette quantisation) to stay under ``--max-kb``.

    .venv/bin/python tools/screenshot.py                       # -> docs/flight.png
    .venv/bin/python tools/screenshot.py --rrd some.rrd --out shot.png --step 28

Needs the viz extra and, on Debian, mesa-vulkan-drivers libvulkan1 libegl1 libegl-mesa0
libgl1 libgl1-mesa-dri libxkbcommon-x11-0 libxcursor1 libxrandr2 libxi6 libx11-xcb1.
Exit code 0 on success, 1 if the viewer could not render (the error is printed).
"""

from __future__ import annotations

import argparse
import io
import logging
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.errors import ExitCode

ROOT = Path(__file__).resolve().parents[2]

log = logging.getLogger("screenshot")


def fly_fig3(workdir: Path, policy_path: Path, port_base: int) -> Path:
    """Fly the Fig. 3 episode: sitl + 4 controller processes (``mav_sat.experiments.harness.mission``);
    its truth file."""
    from mav_sat.experiments.harness.mission import MissionConfig, run_mission
    from mav_sat.learning.episodes import fig3_episode, save_episodes_file

    ep_file = workdir / "fig3.json"
    save_episodes_file(ep_file, fig3_episode())
    out = run_mission(MissionConfig(vehicles=4, policy=str(policy_path), episodes=None, seed=None,
                                    episodes_file=str(ep_file), port_base=port_base, workdir=str(workdir / "mission")))
    log.info("flight: sitl F = %s, simulator F = %s", out.get("sitl_mean_f"), out.get("sim_mean_f"))
    return workdir / "mission" / "truth.jsonl"


def record_fig3(path: Path, policy_path: Path, with_p1: bool = True, truth: Path | None = None) -> None:
    from mav_sat.learning.episodes import fig3_episode
    from mav_sat.policy import load_policy
    from mav_sat.viz import RecordingOptions, record_greedy_episodes, record_optimal_episodes, record_truth_jsonl, start

    policy = load_policy(policy_path)
    episodes = fig3_episode()
    rec = start(RecordingOptions(save_path=path, recording_id="fig3_episode"))
    assert rec is not None
    with rec:
        labels, titles = [], {}
        if truth is not None:
            totals = record_truth_jsonl(rec, truth, label="", blueprint=False)
            labels.append("")
            titles[""] = f"flight: sitl + 4 controllers (ground truth), F = {totals.get(0, '?')}"
        f = record_greedy_episodes(rec, policy, episodes, label="sim", blueprint=False)
        log.info("simulator F = %s", f)
        labels.append("sim")
        titles["sim"] = (f"simulator: greedy N={policy.n_agents} {policy.reward} policy, Fig. 3 episode, "
                         f"F = {f[0]:g}")
        if with_p1:
            res = record_optimal_episodes(rec, policy.scenario, episodes, label="p1", blueprint=False)
            log.info("P1 F = %s", res.per_episode_f)
            labels.append("p1")
            titles["p1"] = f"P1: optimum, known trajectories, F = {res.per_episode_f[0]:g}"
        rec.send_blueprint(labels, q_label="sim", titles=titles)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def shrink_png(png: bytes, max_kb: int, width: int | None) -> bytes:
    """Resize to ``width`` (keeping the aspect) and palette-quantise until under ``max_kb``."""
    from PIL import Image

    img = Image.open(io.BytesIO(png)).convert("RGB")
    if width is not None and img.width > width:
        img = img.resize((width, round(img.height * width / img.width)), Image.Resampling.LANCZOS)
    out = b""
    for colors in (256, 128, 64, 32):
        buf = io.BytesIO()
        img.quantize(colors=colors, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE).save(
            buf, format="PNG", optimize=True)
        out = buf.getvalue()
        if len(out) <= max_kb * 1024:
            break
    return out


def screenshot(rrd: Path, out: Path, step: int, window: str, timeout_s: float, max_kb: int,
               width: int | None, settle_s: float) -> None:
    import rerun.experimental as rx

    from mav_sat.viz import TIMELINE_STEP, rerun_executable

    port = free_port()
    env = dict(os.environ)
    env.setdefault("XDG_RUNTIME_DIR", tempfile.mkdtemp(prefix="rerun-xdg-"))
    cmd = [rerun_executable(), str(rrd), "--headless", "--bind", "127.0.0.1", "--port", str(port),
           "--window-size", window, "--hide-welcome-screen"]
    log.info("starting %s", " ".join(cmd))
    viewer_log = tempfile.NamedTemporaryFile(prefix="rerun-viewer-", suffix=".log", delete=False)
    proc = subprocess.Popen(cmd, stdout=viewer_log, stderr=subprocess.STDOUT, env=env, start_new_session=True)
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        deadline = time.monotonic() + timeout_s
        client = None
        while client is None:
            if proc.poll() is not None:
                raise RuntimeError(f"viewer exited with {proc.returncode}; log: {viewer_log.name}")
            try:
                client = rx.ViewerClient.connect(url)
                client.get_state()
            except Exception as exc:  # noqa: BLE001 - not up yet: retry until the deadline
                client = None
                if time.monotonic() >= deadline:
                    raise TimeoutError(f"viewer on {url} did not answer within {timeout_s} s: {exc}") from exc
                time.sleep(0.5)
        while True:
            st = client.get_state()
            if st.recordings and not st.loading:
                break
            if time.monotonic() >= deadline:
                raise TimeoutError(f"recording not loaded within {timeout_s} s (loading: {st.loading})")
            time.sleep(0.3)
        client.set_time(TIMELINE_STEP, sequence=step, play_state="paused")
        time.sleep(settle_s)  # let the start-up notifications fade and the views paint
        client.set_time(TIMELINE_STEP, sequence=step, play_state="paused")
        png = client.take_screenshot()
        out.parent.mkdir(parents=True, exist_ok=True)
        small = shrink_png(png, max_kb, width)
        tmp = out.with_suffix(".tmp.png")
        tmp.write_bytes(small)
        os.replace(tmp, out)
        log.info("wrote %s (%d KB; viewer PNG %d KB)", out, len(small) // 1024, len(png) // 1024)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)
        viewer_log.close()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], formatter_class=HelpFormatter)
    p.add_argument("--rrd", type=Path, default=None, help="recording to show (default: record Fig. 3 first)")
    p.add_argument("--policy", type=Path, default=None,
                   help="policy file to fly (default: policies/n4_d.npz of this repository)")
    p.add_argument("--no-p1", action="store_true", help="no P1 map")
    p.add_argument("--fly", action="store_true",
                   help="also fly the episode (sitl + 4 controllers, about a minute) and show its ground truth")
    p.add_argument("--truth", type=Path, default=None, help="a sitl --truth file of the Fig. 3 episode to show")
    p.add_argument("--port-base", type=int, default=31000,
                   help="UDP port block of --fly's mission")
    p.add_argument("--out", type=Path, default=None,
                   help="the PNG to write (default: docs/flight.png of this repository)")
    p.add_argument("--step", type=int, default=28, help="time cursor on the step timeline")
    p.add_argument("--window", default="1600x1000", help="viewer window size (logical points)")
    p.add_argument("--width-px", type=int, default=1600, help="width of the written PNG (px)")
    p.add_argument("--max-kb", type=int, default=390, help="largest size of the written PNG (kB)")
    p.add_argument("--timeout-s", type=float, default=60.0, help="bounded wait for the viewer (s)")
    p.add_argument("--settle-s", type=float, default=8.0, help="wait before the screenshot (s)")
    args = p.parse_args(argv)
    args.policy = args.policy or ROOT / "policies" / "n4_d.npz"
    args.out = args.out or ROOT / "docs" / "flight.png"
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    with tempfile.TemporaryDirectory(prefix="mav-sat-shot-") as tmp:
        rrd = args.rrd
        if rrd is None:
            rrd = Path(tmp) / "fig3.rrd"
            truth = args.truth
            if args.fly and truth is None:
                truth = fly_fig3(Path(tmp), args.policy, args.port_base)
            record_fig3(rrd, args.policy, with_p1=not args.no_p1, truth=truth)
        try:
            screenshot(rrd, args.out, args.step, args.window, args.timeout_s, args.max_kb, args.width_px, args.settle_s)
        except (RuntimeError, TimeoutError, OSError) as exc:
            print(f"screenshot: the viewer could not render: {exc}", file=sys.stderr)
            return int(ExitCode.INCOMPLETE)
    return 0

