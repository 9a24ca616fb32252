"""A virtual twin of the paper's rig, calibrated on the model-free baselines.

The truth plant's doubtful values (pump displacement, leakage, friction, air, motor lag,
deadband) are fitted so that PID, PIDVFF and STW reproduce the paper's Tables 2 and 4;
Table 3 is held out and ESMOBC is predicted. ``ehakit calibrate`` runs it::

    from ehakit.calibration import calibrate
    doc = calibrate("calib", seed=1, budget="quick")
    print(doc["objective"], doc["gain_units"])
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ehakit._lazy import lazy_exports

if TYPE_CHECKING:
    from ehakit.calibration.driver import BUDGETS as BUDGETS
    from ehakit.calibration.driver import Budget as Budget
    from ehakit.calibration.driver import CalibrationSetup as CalibrationSetup
    from ehakit.calibration.driver import ResumeError as ResumeError
    from ehakit.calibration.driver import run_search as run_search
    from ehakit.calibration.objective import PENALTY_RATIO as PENALTY_RATIO
    from ehakit.calibration.objective import Evaluation as Evaluation
    from ehakit.calibration.objective import Objective as Objective
    from ehakit.calibration.objective import log_ratio as log_ratio
    from ehakit.calibration.objective import score as score
    from ehakit.calibration.pipeline import calibrate as calibrate
    from ehakit.calibration.space import CATALOGUE as CATALOGUE
    from ehakit.calibration.space import DEFAULT_FIT as DEFAULT_FIT
    from ehakit.calibration.space import FIXED as FIXED
    from ehakit.calibration.space import Parameter as Parameter
    from ehakit.calibration.space import ParameterSpace as ParameterSpace
    from ehakit.calibration.targets import Cell as Cell
    from ehakit.calibration.targets import fit_cells as fit_cells
    from ehakit.calibration.targets import paper_cells as paper_cells

if not TYPE_CHECKING:  # type checkers see the imports above, not a fallback
    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__)
