"""``mav-sat train``: train a team with G or D, write the policy, its curve and checkpoints."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mav_sat._util.cli_options import add_dataclass_options, overrides_from_args
from mav_sat.errors import UsageError, user_values
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoderConfig
from mav_sat.learning.training import TrainConfig

HELP = "train independent Q-learners (tile coding, reward G or D) and write a policy file"

_TRAIN_FIELDS: list[str] = []
_SCENARIO_FIELDS: list[str] = []
_CODER_FIELDS: list[str] = []


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--agents", type=int, default=4, help="number of pursuers N")
    p.add_argument("--targets", type=int, default=2, help="number of rogue drones M")
    p.add_argument("--out", type=Path, required=True, help="policy file to write (.npz)")
    p.add_argument("--resume", action="store_true",
                   help="continue from the checkpoint beside --out (same arguments required)")
    p.add_argument("--checkpoint-every", type=int, default=10_000, metavar="EPISODES",
                   help="write an atomic checkpoint every this many episodes")
    p.add_argument("--eval-final", type=int, default=1000, metavar="K",
                   help="score the final policy on K fixed episodes (seed 12345) into its metadata")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--json", action="store_true", help="print a JSON summary at the end")
    g = p.add_argument_group("training (TrainConfig)")
    from mav_sat.learning.methods import METHODS

    _TRAIN_FIELDS[:] = add_dataclass_options(g, TrainConfig, choices={"method": METHODS})
    s = p.add_argument_group("scenario (Scenario)")
    _SCENARIO_FIELDS[:] = add_dataclass_options(s, Scenario, exclude=("n_agents", "n_targets", "env_id"))
    c = p.add_argument_group("tile coder (TileCoderConfig)")
    _CODER_FIELDS[:] = add_dataclass_options(c, TileCoderConfig)


def run(args: argparse.Namespace) -> int:
    from mav_sat.learning.episodes import sample_episodes
    from mav_sat.learning.methods import configs_for
    from mav_sat.learning.training import Trainer, evaluate_policy, remove_quietly, sidecar_paths, write_curve
    from mav_sat.policy import save_policy

    with user_values():
        scenario = Scenario(n_agents=args.agents, n_targets=args.targets,
                            **overrides_from_args(args, _SCENARIO_FIELDS))
        train_over = overrides_from_args(args, _TRAIN_FIELDS)
        config, coder_cfg = configs_for(train_over.pop("method", "paper"), scenario, **train_over)
        coder_cfg = dataclasses.replace(coder_cfg, **overrides_from_args(args, _CODER_FIELDS))
    if args.checkpoint_every < 1:
        raise UsageError("--checkpoint-every must be >= 1")
    out: Path = args.out
    if out.suffix != ".npz":
        raise UsageError(f"--out must end in .npz, got {out}")
    side = sidecar_paths(out)
    trainer = Trainer(scenario, config, coder_cfg)
    state = None
    if args.resume:
        if not side["checkpoint"].exists():
            raise UsageError(f"--resume: no checkpoint {side['checkpoint']} to resume from")
        state = trainer.load_checkpoint(side["checkpoint"])
        print(f"resuming at episode {state.episodes_done} of {config.episodes}", file=sys.stderr)
    elif side["checkpoint"].exists():
        raise UsageError(f"checkpoint {side['checkpoint']} exists: pass --resume to continue that run, "
                         f"or delete it to start over")

    bar, progress = _progress(not args.no_progress, config.episodes, state.episodes_done if state else 0,
                              f"train N={args.agents} {config.reward}")
    state = trainer.run(state, checkpoint=side["checkpoint"], checkpoint_every=args.checkpoint_every,
                        progress=progress)
    if bar is not None:
        bar.close()
    policy = trainer.policy(state)
    evaluation = {}
    if args.eval_final > 0:
        f = evaluate_policy(policy, sample_episodes(scenario, args.eval_final, 12345))
        evaluation = {"mean_f": float(f.mean()), "std_f": float(f.std()), "n_episodes": int(f.size),
                      "episodes_seed": 12345}
    policy.evaluation = evaluation
    save_policy(policy, out)
    title = f"N={args.agents}, M={args.targets}, reward {config.reward}, seed {config.seed}"
    write_curve(state.curve, side["curve_csv"], side["curve_png"], title)
    remove_quietly(side["checkpoint"])
    summary = {"policy": str(out), "episodes": state.episodes_done, "train_wall_s": round(state.wall_s, 2),
               "final_eval": evaluation, "curve_csv": str(side["curve_csv"])}
    if args.json:
        print(json.dumps(summary))
    else:
        ev = f"{evaluation['mean_f']:.2f} ± {evaluation['std_f']:.2f} on {evaluation['n_episodes']} episodes" \
            if evaluation else "not evaluated"
        print(f"wrote {out} ({state.episodes_done} episodes, {state.wall_s:.1f} s of training); "
              f"greedy F {ev}")
    return 0


def _progress(enabled: bool, total: int, initial: int,
              desc: str) -> tuple[Any, Callable[[int, dict[str, float]], None]]:
    """A tqdm bar on stderr (None when not ``enabled`` or tqdm is missing) and the training's
    progress callback that moves it and shows the latest train and eval F."""
    bar = None
    if enabled:
        try:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=initial, unit="ep", desc=desc, file=sys.stderr, dynamic_ncols=True)
        except ImportError:
            bar = None

    def progress(done: int, stats: dict[str, float]) -> None:
        if bar is not None:
            bar.n = done
            post = {"train_F": f"{stats['train_f']:.1f}"}
            if "eval_f" in stats:
                post["eval_F"] = f"{stats['eval_f']:.2f}"
            bar.set_postfix(post, refresh=False)
            bar.refresh()

    return bar, progress
