"""``mav-sat optimal``: the P1 optimum (known target trajectories) over a set of episodes.

Prints mean F +- std over episodes, the method used and the time; ``--json`` prints one JSON
object instead. Episodes come from ``--episodes K --seed S`` or ``--episodes-file F``
(:func:`mav_sat.learning.episodes.resolve_episodes`, the rule every tool shares).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from mav_sat.learning.episodes import Episodes
    from mav_sat.learning.scenario import Scenario
    from mav_sat.optimal import OptimalResults

HELP = "P1: the optimum team score when target trajectories are known (DP or MILP)"

_SCENARIO_FIELDS_SKIPPED = ("n_agents", "n_targets", "env_id")


def _int_at_least(lo: int, what: str):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} must be an integer >= {lo}, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"{what} must be an integer >= {lo}, got {text!r}")
        return v
    return parse


def _positive_seconds(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"time limit must be a number of seconds > 0, got {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"time limit must be a number of seconds > 0, got {text!r}")
    return v


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mav_sat._util.cli_options import add_dataclass_options
    from mav_sat.learning.scenario import Scenario
    from mav_sat.optimal import METHODS

    parser.add_argument("--agents", type=_int_at_least(1, "--agents"), required=True, metavar="N",
                        help="number of pursuers N")
    parser.add_argument("--targets", type=_int_at_least(1, "--targets"), default=None, metavar="M",
                        help="number of rogue drones M (default: the scenario's, 2)")
    parser.add_argument("--episodes", type=_int_at_least(1, "--episodes"), default=None, metavar="K",
                        help="number of sampled episodes (default: 1000)")
    parser.add_argument("--seed", type=int, default=None, metavar="S",
                        help="seed of the sampled episodes (default: 12345)")
    parser.add_argument("--episodes-file", default=None, metavar="F",
                        help="JSON episodes file instead of --episodes/--seed")
    parser.add_argument("--solver", dest="method", choices=METHODS, default="auto",  # "method" in the JSON
                        help="auto: certified DP where it applies, else MILP; dp; milp (needs highspy)")
    parser.add_argument("--time-limit-s", type=_positive_seconds, default=None, metavar="S",
                        help="MILP time limit per episode in seconds (default: none)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    from mav_sat.viz import add_recording_args

    add_recording_args(parser)
    parser.add_argument("--record-episodes", type=_int_at_least(1, "--record-episodes"), default=3, metavar="K",
                        help="with --save/--rerun-connect: record P1's trajectories of the first K episodes")
    group = parser.add_argument_group("scenario", "override the paper's scenario")
    parser.set_defaults(_scenario_fields=add_dataclass_options(
        group, Scenario, exclude=_SCENARIO_FIELDS_SKIPPED))


def run(args: argparse.Namespace) -> int:
    from mav_sat._util.cli_options import overrides_from_args
    from mav_sat.errors import UserError, user_values
    from mav_sat.learning.episodes import resolve_episodes
    from mav_sat.learning.scenario import Scenario
    from mav_sat.optimal import solve_episodes

    overrides = overrides_from_args(args, args._scenario_fields)
    overrides["n_agents"] = args.agents
    if args.targets is not None:
        overrides["n_targets"] = args.targets
    with user_values():
        scenario = Scenario(**overrides)
        episodes = resolve_episodes(scenario, args.episodes, args.seed, args.episodes_file)
    if args.method in ("milp", "auto"):
        _check_highspy(args.method, scenario)

    bar = _progress_bar(len(episodes))
    try:
        res = solve_episodes(scenario, episodes, method=args.method, time_limit_s=args.time_limit_s,
                             progress=bar.update if bar is not None else None)
    except ImportError as exc:  # highspy missing for episodes the DP cannot certify
        raise UserError(str(exc)) from None
    finally:
        if bar is not None:
            bar.close()

    _record(args, scenario, episodes, res)
    if args.json:
        print(json.dumps(_json_summary(args, scenario, episodes, res)))
    else:
        _print_summary(args, scenario, episodes, res)
    return 0


def _json_summary(args: argparse.Namespace, scenario: Scenario, episodes: Episodes,
                  res: OptimalResults) -> dict[str, Any]:
    """The ``--json`` object: F, what solved each episode, statuses, bounds and gaps, the time."""
    import numpy as np

    statuses = Counter(res.status)
    milp_s = res.solve_s[np.array([m_ == "milp" for m_ in res.method], dtype=bool)]
    methods = Counter(res.method)
    return {
        "mean_f": res.mean_f,
        "std_f": res.std_f,
        "sem_f": res.std_f / max(1, len(episodes) - 1) ** 0.5,
        "n_episodes": len(episodes),
        "per_episode_f": [int(v) for v in res.per_episode_f],
        "method": args.method,
        "methods_used": dict(methods),
        "milp_models": dict(Counter(x for x in res.milp_model if x)),
        "milp_solve_s": {"median": float(np.median(milp_s)) if len(milp_s) else 0.0,
                         "max": float(milp_s.max(initial=0.0))},
        "status_counts": dict(statuses),
        "statuses": list(res.status),
        "all_optimal": res.all_optimal,
        "bounds": [float(v) for v in res.bound],
        "gaps": [float(v) for v in res.gap],
        "max_gap": float(res.gap.max(initial=0.0)),
        "time_s": res.total_wall_s,
        "episodes": ({"file": str(args.episodes_file)} if args.episodes_file is not None
                     else {"n": len(episodes), "seed": 12345 if args.seed is None else args.seed}),
        "scenario": scenario.to_dict(),
    }


def _print_summary(args: argparse.Namespace, scenario: Scenario, episodes: Episodes, res: OptimalResults) -> None:
    """The same in a few lines of text."""
    statuses, methods = Counter(res.status), Counter(res.method)
    src = (f"file {args.episodes_file}" if args.episodes_file is not None
           else f"seed {12345 if args.seed is None else args.seed}")
    print(f"P1 (N={scenario.n_agents}, M={scenario.n_targets}, T={scenario.horizon_steps}): "
          f"mean F = {res.mean_f:.3f} +- {res.std_f:.3f} (std over episodes) "
          f"over {len(episodes)} episodes ({src})")
    print(f"method {args.method}: " + ", ".join(f"{k} x{v}" for k, v in sorted(methods.items()))
          + "; status: " + ", ".join(f"{k} x{v}" for k, v in sorted(statuses.items()))
          + f"; time {res.total_wall_s:.2f} s")
    if not res.all_optimal:
        print(f"not proven optimal: {len(episodes) - statuses['optimal']} episode(s), "
              f"largest gap {100 * res.gap.max():.1f}% (bound - F) / bound; mean bound "
              f"{res.bound.mean():.3f}")


def _check_highspy(method: str, scenario) -> None:
    try:
        import highspy  # noqa: F401
    except ImportError:
        from mav_sat.errors import UserError

        if method == "milp" or 1 < scenario.n_agents < scenario.n_targets:
            raise UserError(f"--solver {method} needs the MILP solver highspy: "
                            f"pip install 'mav_sat[optimal]' (or use --solver dp)") from None


def _progress_bar(total: int):
    """A tqdm bar on stderr for runs long enough to want one; None without tqdm or a tty."""
    if total < 50 or not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, unit="ep", file=sys.stderr, desc="P1")


def _record(args: argparse.Namespace, scenario: Scenario, episodes: Episodes, res: OptimalResults) -> None:
    """With ``--save``/``--rerun-connect``: P1's trajectories recorded the way a flight is (label ``p1``)."""
    from mav_sat.viz import options_from_args, start

    rec = start(options_from_args(args), label="P1")
    if rec is None:
        return
    from mav_sat.viz import record_optimal_episodes

    with rec:
        record_optimal_episodes(rec, scenario, episodes, results=res, max_episodes=args.record_episodes)
