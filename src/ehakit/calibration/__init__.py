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

from ehakit._lazy import lazy_exports

_EXPORTS = {
    "PENALTY_RATIO": "objective",
    "log_ratio": "objective",
    "score": "objective",
    "CATALOGUE": "space",
    "DEFAULT_FIT": "space",
    "FIXED": "space",
    "Parameter": "space",
    "ParameterSpace": "space",
    "Cell": "targets",
    "baseline_cells": "targets",
    "fit_cells": "targets",
    "paper_cells": "targets",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS)
