"""The pieces the posterior calibration (:mod:`ehakit.evidence`) builds on.

- :mod:`ehakit.calibration.targets`: the paper's 36 table cells, each with its role (the
  27 baseline cells are fitted, ESMOBC's nine are the held-out prediction);
- :mod:`ehakit.calibration.space`: rig parameters with argued bounds and unit-cube maps;
- :mod:`ehakit.calibration.objective`: J, the squared log-ratio misfit of the cells.

``ehakit calibrate`` (:mod:`ehakit.evidence.cli`) samples the rigs the paper's evidence
allows; the CMA-ES point fit that produced the ``paper-rig`` preset was superseded by it
(issue 19) and ``paper-rig`` stays a study preset.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ehakit._lazy import lazy_exports

if TYPE_CHECKING:
    from ehakit.calibration.objective import PENALTY_RATIO as PENALTY_RATIO
    from ehakit.calibration.objective import log_ratio as log_ratio
    from ehakit.calibration.objective import score as score
    from ehakit.calibration.space import CATALOGUE as CATALOGUE
    from ehakit.calibration.space import DEFAULT_FIT as DEFAULT_FIT
    from ehakit.calibration.space import FIXED as FIXED
    from ehakit.calibration.space import Parameter as Parameter
    from ehakit.calibration.space import ParameterSpace as ParameterSpace
    from ehakit.calibration.targets import Cell as Cell
    from ehakit.calibration.targets import baseline_cells as baseline_cells
    from ehakit.calibration.targets import fit_cells as fit_cells
    from ehakit.calibration.targets import paper_cells as paper_cells

if not TYPE_CHECKING:  # type checkers see the imports above, not a fallback
    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__)
