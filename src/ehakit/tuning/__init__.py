"""Controller tuning: CMA-ES over log-gains, robust over plant variations, stability-checked.

    from ehakit.tuning import TuneSettings, tune, load_gains
    outcome = tune(TuneSettings("esmobc", budget=150), "tuning")
    gains = load_gains("tuning/esmobc-tuned.toml")     # {"esmobc": Controller}

docs/tuning.md states the objective, the constraint, the files and the measured results.
Names are imported lazily, so ``from ehakit.tuning.cli import tune_command`` (and
``ehakit --help``) does not load numba.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ehakit._lazy import lazy_exports

if TYPE_CHECKING:
    from ehakit.params.search import L_RATIO as L_RATIO
    from ehakit.params.search import Gain as Gain
    from ehakit.tuning.driver import SearchState as SearchState
    from ehakit.tuning.driver import TuneSettings as TuneSettings
    from ehakit.tuning.driver import load_state as load_state
    from ehakit.tuning.driver import paths as paths
    from ehakit.tuning.driver import preflight as preflight
    from ehakit.tuning.driver import run_search as run_search
    from ehakit.tuning.gains import controller_from_gains as controller_from_gains
    from ehakit.tuning.gains import gains_toml as gains_toml
    from ehakit.tuning.gains import load_gains as load_gains
    from ehakit.tuning.gains import write_gains as write_gains
    from ehakit.tuning.objective import Evaluation as Evaluation
    from ehakit.tuning.objective import Objective as Objective
    from ehakit.tuning.objective import Weights as Weights
    from ehakit.tuning.objective import score as score
    from ehakit.tuning.objective import tuning_scenarios as tuning_scenarios
    from ehakit.tuning.pipeline import TuneOutcome as TuneOutcome
    from ehakit.tuning.pipeline import tune as tune
    from ehakit.tuning.report import write_summary as write_summary
    from ehakit.tuning.space import SearchSpace as SearchSpace
    from ehakit.tuning.space import default_space as default_space
    from ehakit.tuning.stability import LoopRule as LoopRule
    from ehakit.tuning.stability import ObserverCheck as ObserverCheck
    from ehakit.tuning.stability import StabilityRules as StabilityRules
    from ehakit.tuning.stability import check_observer as check_observer
    from ehakit.tuning.variations import Variation as Variation
    from ehakit.tuning.variations import sample_variations as sample_variations

if not TYPE_CHECKING:  # type checkers see the imports above, not a fallback
    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__)
