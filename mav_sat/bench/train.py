"""Training speed: agent-steps per second per core, compiled kernel against the plain reference.

Both are measured in this run, in CPU time (process_time, so other load on the machine
does not count), on the same episodes and uniforms (N=4, reward D, the paper's
hyper-parameters and the default tile coder), and the figure is printed as a ratio, so the
number means the same on any machine. Target: >= 1.5 million agent-steps/s per core.

    python tools/bench_train.py [--agents 4] [--episodes 4000] [--reference-episodes 3]

Writes results/bench_train.json and .md (mav_sat.experiments.harness.provenance).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from mav_sat._util.cli_options import HelpFormatter
from mav_sat.experiments.harness import provenance
from mav_sat.learning import qlearning as ql
from mav_sat.learning import qlearning_reference as ref
from mav_sat.learning.episodes import sample_episodes
from mav_sat.learning.kernel_args import KernelArgs, kernel_args
from mav_sat.learning.methods import configs_for
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoder, TileCoderConfig
from mav_sat.learning.training import TrainConfig


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0], formatter_class=HelpFormatter)
    ap.add_argument("--agents", type=int, default=4, help="team size N")
    ap.add_argument("--episodes", type=int, default=4000, help="episodes timed for the kernel")
    ap.add_argument("--reference-episodes", type=int, default=3, help="episodes timed for the reference")
    ap.add_argument("--repeats", type=int, default=3, help="kernel timings; the best is reported")
    provenance.add_result_options(ap)
    return ap


def main(argv: list[str] | None = None) -> int:
    ap = _parser()
    args = ap.parse_args(argv)
    run = provenance.start_cli("bench_train", args, argv)
    sc = Scenario(n_agents=args.agents)
    coder = TileCoder.build(TileCoderConfig())
    rng = np.random.default_rng(0)
    e = args.episodes
    traj = sample_episodes(sc, e, rng).trajectories(sc)
    rand = rng.random((e, sc.horizon_steps, sc.n_agents, 2))
    shape = (sc.n_agents, coder.config.n_rows, sc.n_actions)
    cfg = TrainConfig(reward="D")  # the paper's hyper-parameters
    kargs = kernel_args(sc, coder, cfg)

    def kernel_cpu_s(kargs: KernelArgs) -> float:
        w = np.zeros(shape, np.float32)
        ql.train_chunk(w, traj[:2], rand[:2], 0, *kargs.train, np.empty(2))  # compile
        best = np.inf
        for _ in range(args.repeats):
            w = np.zeros(shape, np.float32)
            t0 = time.process_time()
            ql.train_chunk(w, traj, rand, 0, *kargs.train, np.empty(e))
            best = min(best, time.process_time() - t0)
        return best

    steps = e * sc.horizon_steps * sc.n_agents
    k_rate = steps / kernel_cpu_s(kargs)
    # the 'scaled' method on the same episodes: same state and tile coder on this
    # area, plus the shaping potential per agent-step
    scaled_cfg, scaled_coder = configs_for("scaled", sc, reward="D")
    s_rate = steps / kernel_cpu_s(kernel_args(sc, TileCoder.build(scaled_coder), scaled_cfg))

    r = args.reference_episodes
    w_ref = np.zeros(shape, np.float32)
    t0 = time.process_time()
    ref.train_reference(sc, coder, w_ref, traj[:r], rand[:r], 0, cfg.alpha0, cfg.alpha_decay, cfg.epsilon0,
                        cfg.epsilon_decay, cfg.gamma, cfg.reward, cfg.empty_distance_m)
    r_rate = r * sc.horizon_steps * sc.n_agents / (time.process_time() - t0)

    ratio = k_rate / r_rate
    lines = [f"N={sc.n_agents}, reward D, {coder.config.n_tilings} tilings x 2^{coder.config.bits} rows, one core",
             f"compiled kernel: {k_rate / 1e6:.3f} M agent-steps/s per core, CPU time ({e} episodes, best of "
             f"{args.repeats})",
             f"plain reference: {r_rate / 1e6:.6f} M agent-steps/s per core ({r} episodes), measured in the same run",
             f"ratio kernel / reference: {ratio:,.0f}x",
             f"method 'scaled' (shaping {scaled_cfg.shaping_per_m} / m): {s_rate / 1e6:.3f} M agent-steps/s per core; "
             f"cost per agent-step scaled / paper: {k_rate / s_rate:.2f}",
             f"target 1.5 M agent-steps/s per core: {'met' if k_rate >= 1.5e6 else 'NOT met'} "
             f"({k_rate / 1.5e6:.2f} of target)"]
    print("\n  ".join(lines))
    figures = {"kernel_agent_steps_per_cpu_s": k_rate, "reference_agent_steps_per_cpu_s": r_rate,
               "ratio_kernel_to_reference": ratio, "scaled_agent_steps_per_cpu_s": s_rate,
               "cost_ratio_scaled_to_paper": k_rate / s_rate, "target_agent_steps_per_cpu_s": 1.5e6,
               "target_met": bool(k_rate >= 1.5e6)}
    config = {"agents": sc.n_agents, "reward": "D", "episodes": e, "reference_episodes": r, "repeats": args.repeats,
              "tilings": coder.config.n_tilings, "bits": coder.config.bits, "clock": "time.process_time"}
    print(f"  -> {provenance.write_result(run, figures, lines, args.results, config)}")
    return 0
