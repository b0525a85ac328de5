"""Learning methods by name: the paper's, and recipes that go beyond it.

A method is a recipe that turns a scenario into a :class:`~mav_sat.learning.training.TrainConfig`
and a :class:`~mav_sat.learning.tiles.TileCoderConfig`. Every method keeps the paper's sensing
and policy format (the 18-number state of ``mav_sat.learning.features``, a hashed tile coder,
one weight table per agent, the greedy rule of ``mav_sat.policy``), so a policy of any method
flies on the onboard controller unchanged: what differs is only how the weights are learned
and the tile coder's widths, which the policy file records. The method's name goes into
``TrainConfig.method`` and so into the policy's metadata, with :data:`DEVIATIONS` saying what
it changes from the paper.

* ``paper``: the paper's hyper-parameters unchanged (the default of ``mav-sat train``).
* ``scaled``: tile widths along lengths scaled with the area (25 m per 50 m of side) and
  potential-based shaping (``TrainConfig.shaping_per_m``, training only), on the paper's budget
  of 100,000 episodes; a different ``episodes`` stretches the step-size and exploration decays
  so they end where the paper's end after its 100,000 episodes. (A budget scaled with the
  horizon was tried and dropped: with shaping it gained no more than either alone, for three
  times the training time; ``tools/ablation.py --beyond`` makes the table.)

numpy only (plus the project's config modules); never imports MAVLink code. The names and
their deviations live in :mod:`mav_sat.learning.method_names`, which training reads too.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

from mav_sat.learning.method_names import DEVIATIONS, METHODS
from mav_sat.learning.scenario import Scenario
from mav_sat.learning.tiles import TileCoderConfig
from mav_sat.learning.training import TrainConfig

PAPER_EPISODES = 100_000
PAPER_DECAY = 0.99997
PAPER_AREA_M = 50.0


#: The ``scaled`` recipe's shaping weight (reward per metre).
SCALED_SHAPING_PER_M = 0.05


def configs_for(method: str, scenario: Scenario, **train_overrides: Any) -> tuple[TrainConfig, TileCoderConfig]:
    """The training and tile-coder configuration of ``method`` for ``scenario``.

    ``train_overrides`` are further :class:`TrainConfig` fields (``seed``, ``reward``, and for
    ``scaled`` also ``episodes``; the decays follow it).

    Raises:
        ValueError: an unknown method.
    """
    if method not in DEVIATIONS:
        raise ValueError(f"unknown learning method {method!r}; known: {list(METHODS)}")
    if method == "paper":
        return TrainConfig(**train_overrides), TileCoderConfig()
    side = max(scenario.area_x_m, scenario.area_y_m)
    coder = TileCoderConfig(length_width_m=TileCoderConfig().length_width_m * side / PAPER_AREA_M)
    over = dict(train_overrides)
    episodes = int(over.pop("episodes", PAPER_EPISODES))
    decay = PAPER_DECAY ** (PAPER_EPISODES / episodes)
    base = TrainConfig(episodes=episodes, alpha_decay=decay, epsilon_decay=decay,
                       shaping_per_m=SCALED_SHAPING_PER_M, method=method)
    return replace(base, **over), coder

