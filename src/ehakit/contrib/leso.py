"""Linear extended state observer (LESO) in the bandwidth parameterisation, discretised.

A plant of relative degree ``m`` written as a chain of integrators with a lumped
"total disturbance" f, ``y^(m) = f + b0 u``, has the extended state
``z = [y, y', ..., y^(m-1), f]`` of ``n = m + 1`` entries. The continuous LESO

    z' = A z + B b0 u + Lc (y - z1),    Lc = [C(n,1) wo, C(n,2) wo², ..., wo^n]

puts all n observer poles at ``-wo`` (for the EHA's third-order model, n = 4:
``Lc = [4 wo, 6 wo², 4 wo³, wo⁴]``).

Discretisation (the one of G. Herbst, "Practical active disturbance rejection control",
arXiv:1908.04610, and of the ``pyadrc`` package): the chain is discretised exactly for a
held input (``Ad`` the Taylor series of exp(A Ts), ``Bd = b0 [Ts^(n-1)/(n-1)!, ..., Ts, 0]``)
and the observer is a *current* estimator: predict ``z- = Ad z + Bd u[k-1]``, then correct
with the sample's own measurement, ``z = z- + L (y[k] - z-1)``, so the law at sample k
uses y[k]. The gains put all n poles of ``(I - L C) Ad`` at ``z0 = exp(-wo Ts)``
(:func:`discrete_gains`; closed forms for n = 2, 3, 4, derived symbolically). As Ts -> 0,
``L / Ts -> Lc``.

What differs from ``pyadrc.StateSpace``: it covers first- and second-order plants
(n = 2, 3) only, and takes the observer bandwidth as ``k_eso * w_cl``; the EHA needs
n = 4. For n = 3 the gains and the update here equal pyadrc's to rounding
(tests/test_adrc.py). The model-assisted observer of :mod:`ehakit.contrib.adrc`
replaces the prediction ``Ad z + Bd u`` by the design model integrated over the period.
"""

from __future__ import annotations

import math

import numpy as np

from ehakit._jit import njit


def continuous_gains(n: int, wo: float) -> np.ndarray:
    """Bandwidth-parameterised continuous gains ``C(n, i) wo^i``, i = 1..n [1/s^i]."""
    return np.array([math.comb(n, i) * wo**i for i in range(1, n + 1)], dtype=float)


@njit
def discrete_gains(n, wo, ts):
    """Current-estimator gains ``(l1, l2, l3, l4)``: all poles of (I - L C) Ad at exp(-wo ts).

    Closed forms for n = 2, 3, 4 (n = 2 and 3 are pyadrc's); entries past n are 0, and an
    unsupported n gives NaN.
    """
    z = math.exp(-wo * ts)
    a = 1.0 - z
    if n == 2:
        return 1.0 - z * z, a * a / ts, 0.0, 0.0
    if n == 3:
        return 1.0 - z * z * z, 1.5 * a * a * (1.0 + z) / ts, a * a * a / (ts * ts), 0.0
    if n == 4:
        return (
            1.0 - z * z * z * z,
            a * a * (11.0 * z * z + 14.0 * z + 11.0) / (6.0 * ts),
            2.0 * a * a * a * (1.0 + z) / (ts * ts),
            a * a * a * a / (ts * ts * ts),
        )
    return math.nan, math.nan, math.nan, math.nan


@njit
def chain_predict(z, n, b0, u, ts):
    """``z <- Ad z + Bd u`` for the n-state integrator chain, exactly (in place)."""
    # Ad[i, j] = ts^(j-i) / (j-i)!; the input enters state n-2 (the last before f) with
    # Bd[i] = b0 ts^(n-1-i) / (n-1-i)!.
    for i in range(n):
        acc = 0.0
        term = 1.0
        for j in range(i, n):
            acc += term * z[j]
            term *= ts / (j - i + 1)
        if i <= n - 2:
            coef = 1.0
            for q in range(1, n - i):
                coef *= ts / q
            acc += coef * b0 * u
        z[i] = acc


@njit
def correct(z, n, gains, y):
    """``z <- z + L (y - z1)`` (in place, ``gains`` from :func:`discrete_gains`); returns
    the innovation ``y - z1`` [rad]."""
    e = y - z[0]
    for i in range(n):
        z[i] += gains[i] * e
    return e


@njit(inline="always")
def _binom(m, i):
    out = 1.0
    for q in range(1, i + 1):
        out = out * (m - q + 1) / q
    return out


@njit
def law(z, n, wc, b0, r, rd, rdd, jerk, u_limit):
    """Linear ADRC law ``(r^(m) + sum k_i (r^(i) - z_i+1) - f) / b0``, clipped to ±u_limit.

    m = n - 1 is the plant's order; ``(r, rd, rdd, jerk)`` are the reference and its
    derivatives (those past r^(m) are unused; r^(m) is feedforward only). The gains
    ``k_i = C(m, i) wc^(m-i)`` put the chain's closed-loop poles at ``-wc``.
    """
    refs = (r, rd, rdd, jerk)
    m = n - 1
    acc = refs[m] - z[m]
    for i in range(m):
        acc += _binom(m, i) * wc ** (m - i) * (refs[i] - z[i])
    u = acc / b0
    return min(max(u, -u_limit), u_limit)
