"""The paper's evidence about its rig, and the rigs it allows (``ehakit calibrate``).

One concept a module (docs/evidence.md):

- :mod:`~ehakit.evidence.prior`: the uncertain rig values and their argued ranges;
- :mod:`~ehakit.evidence.terms`: the paper's statements as soft likelihood terms;
- :mod:`~ehakit.evidence.likelihood`: the baseline cells and the terms on the batch engine;
- :mod:`~ehakit.evidence.sampler`: emcee, resumable chains, diagnostics;
- :mod:`~ehakit.evidence.report`: the posteriors compared, ensembles, presets;
- :mod:`~ehakit.evidence.pipeline`: ``calibrate`` end to end; ``cli``: the command;
- :mod:`~ehakit.evidence.ensemble`: stores and loads ensembles of posterior rigs (the
  format ``ehakit reproduce`` reads).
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
