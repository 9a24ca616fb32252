"""The tanh ESMO inside its boundary layer: poles and bounds against the observer code."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehakit.analysis.boundary_layer import (
    REDUCED,
    continuous_poles,
    discrete_matrix,
    discrete_poles,
    max_stable_sample_time,
    model_slopes,
    stable_L_interval,
)
from ehakit.model import pack_model
from ehakit.observers.esmo import ESMO, propagate
from ehakit.params.rig import ModelParams

OMEGA = 120.0
ETA = 2.0
Y = 0.6  # rad, the held angle
# f1 = 0 (no friction), f2 = 0 (no leakage, negligible Da): the reduced model s^4 + L(s+w)^3.
FLAT = ModelParams(Ba=0.0, Af=0.0, Ct=0.0, Da=1e-12)


def free_error(model, L, ts, substeps, n_samples, size=1e-6):
    """Run two ESMOs on the same held y, u = 0, from the equilibrium x^ = [y, 0, 0, 0] and
    from a perturbation of it (``size`` in rad, rad/s, then scaled by ω, ω²); the difference
    is the free error. Returns the differences after each sample, shape (n_samples + 1, 4),
    and the initial one."""
    o = ESMO(omega=OMEGA, eta=ETA, eps=ETA / L, substeps=substeps).pack()
    m = pack_model(model)
    base = np.array([Y, 0.0, 0.0, 0.0])
    d0 = size * np.array([1.0, 1.0, OMEGA, OMEGA**2])
    pert = base + d0
    out = [d0]
    for _ in range(n_samples):
        propagate(o, m, base, Y, 0.0, ts)
        propagate(o, m, pert, Y, 0.0, ts)
        out.append(pert - base)
    return np.array(out), d0


def predicted_error(Phi, d0, n_samples):
    out = [d0]
    for _ in range(n_samples):
        out.append(Phi @ out[-1])
    return np.array(out)


SCALE = np.array([1.0, 1.0, OMEGA, OMEGA**2])


def test_reduced_smallest_L_is_nine_eighths_omega():
    # Routh on s^4 + L s^3 + 3wL s^2 + 3w^2 L s + w^3 L: stable iff L > 9w/8.
    lo, hi = stable_L_interval(OMEGA)
    assert lo == pytest.approx(9 * OMEGA / 8, rel=1e-8)
    assert math.isinf(hi)
    poles = continuous_poles(OMEGA, 9 * OMEGA / 8)
    assert np.max(poles.real) == pytest.approx(0.0, abs=1e-6 * OMEGA)


@pytest.mark.parametrize("factor", [0.95, 1.05])
def test_reduced_L_bound_holds_for_the_observer_code(factor):
    # Nearly continuous update (1 us Euler steps) with f1 = f2 = 0: the ESMO's free error
    # follows the boundary-layer model sample for sample while |x~1| < 0.1 mrad, far inside
    # the 16 mrad layer (tanh's cubic term is 1e-5 relative there, and 1.6 s of phase
    # accumulate it; measured 2e-4 of the largest size, asserted 1e-3); it grows below
    # 9w/8 and decays above.
    L = factor * 9 * OMEGA / 8
    ts, substeps, n = 1e-3, 1000, 3000
    got, d0 = free_error(FLAT, L, ts, substeps, n)
    want = predicted_error(discrete_matrix(OMEGA, L, ts, substeps), d0, n)
    size = np.linalg.norm(want / SCALE, axis=1)
    linear = np.cumprod(np.abs(want[:, 0]) < 1e-4).astype(bool)  # until it first leaves
    err = np.linalg.norm((got - want) / SCALE, axis=1)
    assert linear.sum() > n // 3
    assert np.all(err[linear] <= 1e-3 * size[linear].max())
    assert (size[-1] > size[n // 2]) == (factor < 1.0)


def test_discrete_poles_are_those_of_the_observer_code_at_standstill():
    # The finite-difference Jacobian of one `propagate` at standstill (f1' = -3840 1/s,
    # f2's slopes at y) equals (I + h M)^N to 1e-6 relative.
    L, ts, n = 250.0, 1e-3, 10
    m = ModelParams()
    o = ESMO(omega=OMEGA, eta=ETA, eps=ETA / L, substeps=n).pack()
    pm = pack_model(m)
    base = np.array([Y, 0.0, 0.0, 0.0])
    steps = np.array([1e-7, 1e-7, 1e-5, 1e-3])
    cols = []
    for i, h in enumerate(steps):
        plus, minus = base.copy(), base.copy()
        plus[i] += h
        minus[i] -= h
        propagate(o, pm, plus, Y, 0.0, ts)
        propagate(o, pm, minus, Y, 0.0, ts)
        cols.append((plus - minus) / (2 * h))
    J = np.array(cols).T
    predicted = discrete_matrix(OMEGA, L, ts, n, model_slopes(m, Y, 0.0))
    scale = np.array([1.0, 1.0, OMEGA, OMEGA**2])
    Js, Ps = J * scale[None, :] / scale[:, None], predicted * scale[None, :] / scale[:, None]
    np.testing.assert_allclose(Js, Ps, rtol=1e-6, atol=1e-6 * np.abs(Ps).max())


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_largest_observer_sample_time_at_standstill_holds_for_the_observer_code(factor):
    # At standstill the friction slope -3840 1/s limits forward Euler: h < 2/3840 per
    # substep, so Ts_max ≈ 5.2 ms with 10 substeps. Just below, the free error of the
    # observer code decays; just above, it grows, as the predicted poles say, sample for
    # sample while it stays in the linear range (|x~2| < 1e-6 rad/s: tanh(100 v) is linear).
    L, n = 250.0, 10
    slopes = model_slopes(ModelParams(), Y, 0.0)
    ts_max = max_stable_sample_time(OMEGA, L, n, slopes)
    assert ts_max == pytest.approx(n * 2 / 3840, rel=0.01)
    ts = factor * ts_max
    got, d0 = free_error(ModelParams(), L, ts, n, 400, size=1e-9)
    want = predicted_error(discrete_matrix(OMEGA, L, ts, n, slopes), d0, 400)
    size = np.linalg.norm(want / SCALE, axis=1)
    linear = np.cumprod(size < 1e-6).astype(bool)
    err = np.linalg.norm((got - want) / SCALE, axis=1)
    assert np.all(err[linear] <= 1e-3 * size[linear])
    rho = np.abs(discrete_poles(OMEGA, L, ts, n, slopes)).max()
    assert (rho > 1.0) == (factor > 1.0)
    growth = np.linalg.norm(got[-1] / SCALE) / np.linalg.norm(got[200] / SCALE)
    assert (growth > 1.0) == (factor > 1.0)


def test_discrete_L_interval_edges_are_stability_changes():
    lo, hi = stable_L_interval(OMEGA, REDUCED, 1e-3, 10)
    assert 9 * OMEGA / 8 < lo < 1.1 * 9 * OMEGA / 8  # Euler costs a little at the low end
    assert hi == pytest.approx(2e4, rel=0.05)  # the fast pole near -L needs L h < 2
    for edge in (lo, hi):
        inside = np.abs(discrete_poles(OMEGA, edge, 1e-3, 10)).max()
        assert inside == pytest.approx(1.0, abs=1e-6)
