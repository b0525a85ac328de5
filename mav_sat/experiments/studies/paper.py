"""Numbers reported in the paper (Valianti et al.), for side-by-side comparison only."""

from __future__ import annotations

#: Table 1: mean F and std over 20 runs, keyed by (number of agents, method).
TABLE1: dict[tuple[int, str], tuple[float, float]] = {
    (2, "G"): (30.28, 2.69),
    (2, "D"): (33.96, 2.27),
    (2, "P1"): (46.67, 0.45),
    (4, "G"): (37.55, 1.98),
    (4, "D"): (44.20, 0.86),
    (4, "P1"): (46.65, 0.44),
}


def paper_value(n_agents: int, method: str) -> tuple[float, float] | None:
    """``(mean, std)`` of F in the paper's Table 1, or None where the paper has no entry."""
    return TABLE1.get((n_agents, method))
