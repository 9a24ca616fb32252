"""The tables' misfit: squared log-ratios of simulated to paper indexes.

    J = sum over cells of ln(sim_c / paper_c)²

A cell whose run diverged (or gave no positive value) counts as a factor
:data:`PENALTY_RATIO` off, and so does any ratio beyond it, so J stays finite and a
diverging rig is always worse than any finishing one within that factor. The posterior
calibration (:mod:`ehakit.evidence.likelihood`) builds its likelihood on J.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping

from ehakit.calibration.targets import Cell

# A diverged run (or an invalid candidate) scores as if each of its indexes were 100x off.
PENALTY_RATIO = 100.0
"""The ratio a diverged run (or an invalid candidate) scores for each of its indexes [-]."""
CellKey = tuple[str, str, str]


def log_ratio(sim: float, paper: float) -> float:
    """ln(sim/paper), with NaN or non-positive ``sim`` and far-off ratios capped at the penalty."""
    cap = math.log(PENALTY_RATIO)
    if not (sim > 0 and math.isfinite(sim)):
        return cap
    return min(max(math.log(sim / paper), -cap), cap)


def score(sims: Mapping[CellKey, float], cells: Iterable[Cell]) -> float:
    """J = sum of squared log-ratios over ``cells`` (dimensionless)."""
    return float(sum(log_ratio(sims.get(c.key, math.nan), c.paper) ** 2 for c in cells))
