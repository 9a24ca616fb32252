"""Estimate quality: targets follow the design model, ratios mean what they say."""

from __future__ import annotations

import numpy as np

from ehakit.estimation import error_ratio, error_ratios, estimate_targets
from ehakit.model import f2, pack_model
from ehakit.params import ModelParams


def _log(n: int = 400, seed: int = 1) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    return {
        "theta": 0.5 + 0.3 * np.sin(2 * np.pi * t),
        "omega": 0.3 * 2 * np.pi * np.cos(2 * np.pi * t),
        "x3": 40 * np.sin(3 * t) + rng.normal(0, 1, n),
        "d1": 5 * np.cos(7 * t),
        "d2": 1e4 * np.sin(5 * t),
    }


def test_the_disturbance_target_is_the_models_offset_cost_exactly():
    """xhe's target uses f2(x3) - f2(x3 + d1) = Kb Ct d1 (f2 is linear in x3)."""
    log, model = _log(), ModelParams()
    m = pack_model(model)
    cost = np.array(
        [f2(m, a, b, c) - f2(m, a, b, c + d)
         for a, b, c, d in zip(log["theta"], log["omega"], log["x3"], log["d1"], strict=True)]
    )  # fmt: skip
    want = log["d2"] + np.gradient(log["d1"], 1e-3) + cost
    got = estimate_targets(log, model, 1e-3)["xhe"]
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9 * np.abs(want).max())


def test_a_perfect_estimate_scores_0_and_a_zero_estimate_scores_1():
    log, model = _log(), ModelParams()
    targets = estimate_targets(log, model, 1e-3)
    perfect = {**log, **{f"xh{k[2:]}": v for k, v in targets.items()}}
    for name, value in error_ratios(perfect, model, 1e-3).items():
        assert value == 0.0, name
    nothing = {**log, "xh2": 0 * log["omega"], "xh3": 0 * log["x3"], "xhe": 0 * log["d2"]}
    for name, value in error_ratios(nothing, model, 1e-3, start=100).items():
        assert abs(value - 1.0) < 1e-12, name


def test_ratios_reduce_row_wise_over_a_batch():
    a = np.array([[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]])
    b = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    r = error_ratio(a, b)
    assert r[0] == 0.0 and np.isinf(r[1])
