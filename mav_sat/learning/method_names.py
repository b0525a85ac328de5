"""The learning methods' names and what each changes from the paper, apart from their recipes
(:mod:`mav_sat.learning.methods`), so that training can name a policy's method in its metadata
without importing the recipes that build on it."""

from __future__ import annotations

#: What each method changes from the paper (stored in the policy metadata).
DEVIATIONS: dict[str, str] = {
    "paper": "none: the paper's hyper-parameters and tile coder",
    "scaled": ("tile length width 25 m x (area side / 50 m); the paper's 100,000 episodes (another "
               "budget stretches the decays to end at the paper's final alpha and epsilon); "
               "potential-based shaping during training only (Phi_j = -shaping_per_m x distance to the "
               "nearest target no other agent detects, true positions); state, tile hash and policy "
               "format unchanged"),
}
METHODS = tuple(DEVIATIONS)
