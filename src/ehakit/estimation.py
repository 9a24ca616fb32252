"""How well the ESMO estimates: each estimate against what it converges to, as ratios.

The ESMO (equations.md §4) has no state for the mismatched disturbance d1, so in sliding
mode its estimates settle on (docs/model.md, "The design model"):

=========  =====================================================  ===========
estimate   target                                                 unit
=========  =====================================================  ===========
``xh2``    the true velocity x2 (``omega``)                       rad/s
``xh3``    x3 + d1 (``x3`` = true Da·PL/Ja plus ``d1``)           rad/s²
``xhe``    d2 + ḋ1 + f2(x3) − f2(x3 + d1) = d2 + ḋ1 + Kb·Ct·d1    rad/s³
=========  =====================================================  ===========

where f2 and Kb are the design model's (eq. 7) with the controller's nominal parameters.
The *error ratio* of an estimate over a window is rms(estimate − target) / rms(target): 0
is a perfect estimate, 1 an estimate that explains nothing (as good as predicting 0). All
functions reduce along the last axis, so one call serves one run (1-D) or many (rows).
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from ehakit.params.rig import ModelParams

#: The ESMO's estimates, in the order of the figures (Figs. 8, 9, 10).
ESTIMATES = ("xh2", "xh3", "xhe")
#: What each estimate is compared with, in words (figure legends, report warnings).
TARGET_LABELS = {
    "xh2": "true velocity x2",
    "xh3": "x3 + d1",
    "xhe": "d2 + ḋ1 + Kb·Ct·d1",
}
#: The paper's figure of each estimate.
PAPER_FIGURES = {"xh2": 8, "xh3": 9, "xhe": 10}
#: An estimate whose error ratio exceeds this explains less than half of its target.
EXPLAINS_NOTHING = 0.5


def chamber_stiffness(model: ModelParams, x1: np.ndarray) -> np.ndarray:
    """Kb(x1) = β/(V01 + Da x1) + β/(V02 − Da x1) [Pa/m³] of the design model, vectorised."""
    return model.beta / (model.V01 + model.Da * x1) + model.beta / (model.V02 - model.Da * x1)


def estimate_targets(
    log: Mapping[str, np.ndarray], model: ModelParams, sample_time: float
) -> dict[str, np.ndarray]:
    """The target of each estimate of :data:`ESTIMATES`, from a run's logged truth.

    ``log`` maps the engine's log columns (``theta``, ``omega``, ``x3``, ``d1``, ``d2``;
    see :data:`ehakit.sim.kernel.FULL_COLUMNS`) to arrays of samples along the last axis;
    ``sample_time`` [s] spaces them (ḋ1 by central differences). ``model`` is the
    controller's nominal model.
    """
    x1, d1 = np.asarray(log["theta"], float), np.asarray(log["d1"], float)
    d1_rate = np.gradient(d1, sample_time, axis=-1) if d1.shape[-1] > 1 else np.zeros_like(d1)
    return {
        "xh2": np.asarray(log["omega"], float),
        "xh3": np.asarray(log["x3"], float) + d1,
        "xhe": np.asarray(log["d2"], float)
        + d1_rate
        + chamber_stiffness(model, x1) * model.Ct * d1,
    }


def error_ratio(estimate: np.ndarray, target: np.ndarray) -> np.ndarray:
    """rms(estimate − target) / rms(target) along the last axis (inf where the target is 0)."""
    e = np.asarray(estimate, float) - np.asarray(target, float)
    num = np.sqrt(np.mean(e**2, axis=-1))
    den = np.sqrt(np.mean(np.asarray(target, float) ** 2, axis=-1))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(den > 0, num / np.where(den > 0, den, 1.0), np.inf)


def error_ratios(
    log: Mapping[str, np.ndarray], model: ModelParams, sample_time: float, start: int = 0
) -> dict[str, np.ndarray]:
    """:func:`error_ratio` of every estimate over the samples from ``start`` on.

    ``log`` must also hold the estimates ``xh2``, ``xh3``, ``xhe``. The targets are
    computed over the whole log (ḋ1 needs neighbours), then windowed.
    """
    targets = estimate_targets(log, model, sample_time)
    return {
        name: error_ratio(np.asarray(log[name], float)[..., start:], targets[name][..., start:])
        for name in ESTIMATES
    }


__all__ = [
    "ESTIMATES",
    "EXPLAINS_NOTHING",
    "PAPER_FIGURES",
    "TARGET_LABELS",
    "chamber_stiffness",
    "error_ratio",
    "error_ratios",
    "estimate_targets",
]
