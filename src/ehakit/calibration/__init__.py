"""A virtual twin of the paper's rig, calibrated on the model-free baselines.

The truth plant's doubtful values (pump displacement, leakage, friction, air, motor lag,
deadband) are fitted so that PID, PIDVFF and STW reproduce the paper's Tables 2 and 4;
Table 3 is held out and ESMOBC is predicted. ``ehakit calibrate`` runs it::

    from ehakit.calibration import calibrate
    doc = calibrate("calib", seed=1, budget="quick")
    print(doc["objective"], doc["gain_units"])
"""

from __future__ import annotations

from ehakit._lazy import lazy_exports

_EXPORTS = {
    "BUDGETS": "driver",
    "Budget": "driver",
    "CalibrationSetup": "driver",
    "ResumeError": "driver",
    "run_search": "driver",
    "PENALTY_RATIO": "objective",
    "Evaluation": "objective",
    "Objective": "objective",
    "log_ratio": "objective",
    "score": "objective",
    "CATALOGUE": "space",
    "DEFAULT_FIT": "space",
    "FIXED": "space",
    "Parameter": "space",
    "ParameterSpace": "space",
    "Cell": "targets",
    "fit_cells": "targets",
    "paper_cells": "targets",
    "calibrate": "pipeline",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS)
