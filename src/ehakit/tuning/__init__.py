"""Controller tuning: CMA-ES over log-gains, robust over plant variations, stability-checked.

    from ehakit.tuning import TuneSettings, tune, load_gains
    outcome = tune(TuneSettings("esmobc", budget=150), "tuning")
    gains = load_gains("tuning/esmobc-tuned.toml")     # {"esmobc": Controller}

docs/tuning.md states the objective, the constraint, the files and the measured results.
Names are imported lazily, so ``from ehakit.tuning.cli import tune_command`` (and
``ehakit --help``) does not load numba.
"""

from __future__ import annotations

from ehakit._lazy import lazy_exports

_EXPORTS = {
    "SearchState": "ehakit.tuning.driver",
    "TuneSettings": "ehakit.tuning.driver",
    "load_state": "ehakit.tuning.driver",
    "paths": "ehakit.tuning.driver",
    "preflight": "ehakit.tuning.driver",
    "run_search": "ehakit.tuning.driver",
    "controller_from_gains": "ehakit.tuning.gains",
    "gains_toml": "ehakit.tuning.gains",
    "load_gains": "ehakit.tuning.gains",
    "write_gains": "ehakit.tuning.gains",
    "Evaluation": "ehakit.tuning.objective",
    "Objective": "ehakit.tuning.objective",
    "Weights": "ehakit.tuning.objective",
    "score": "ehakit.tuning.objective",
    "tuning_scenarios": "ehakit.tuning.objective",
    "TuneOutcome": "ehakit.tuning.pipeline",
    "tune": "ehakit.tuning.pipeline",
    "write_summary": "ehakit.tuning.report",
    "L_RATIO": "ehakit.tuning.space",
    "Gain": "ehakit.tuning.space",
    "SearchSpace": "ehakit.tuning.space",
    "default_space": "ehakit.tuning.space",
    "LoopRule": "ehakit.tuning.stability",
    "ObserverCheck": "ehakit.tuning.stability",
    "StabilityRules": "ehakit.tuning.stability",
    "check_observer": "ehakit.tuning.stability",
    "Variation": "ehakit.tuning.variations",
    "sample_variations": "ehakit.tuning.variations",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS)
