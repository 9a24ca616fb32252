"""The paper's evidence about its rig, and the rigs it allows.

:mod:`ehakit.evidence.ensemble` stores and loads ensembles of posterior rigs (the format
``ehakit reproduce`` reads).
"""

from ehakit.evidence.ensemble import (
    Ensemble,
    Member,
    apply_readings,
    load_ensemble,
    readings_of,
    save_ensemble,
    shipped_ensembles,
)

__all__ = [
    "Ensemble",
    "Member",
    "apply_readings",
    "load_ensemble",
    "readings_of",
    "save_ensemble",
    "shipped_ensembles",
]
