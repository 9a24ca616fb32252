"""Theorem 2's convergence rate Γc for the ESMOBC gains (the part computable without ρiM).

    V_c' <= -Γc V_c + Πc,   Γc = min(2 λmin(K), 2 λmin(T), Γ_ESMO)
    K = diag(k1 - ½, k2 - ½, k3 - ½),   T = diag(1/T1 - 1, 1/T2 - 1)

(the paper's eqs. 29-31). Πc = Π_ESMO + ρ1M²/2 + ρ2M²/2 needs bounds ρiM on the virtual
controls' derivatives, which the paper does not give; it is not computed. Γc > 0 needs
k_i > ½, T_i < 1 s and Γ_ESMO > 0; with the paper's ω the last fails (see theorem1).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Theorem2Rate:
    """Terms of Γc [1/s]: ``gain_term`` 2 min(k_i - ½), ``filter_term`` 2 min(1/T_i - 1),
    ``esmo_term`` Γ_ESMO; ``rate`` their minimum and ``limited_by`` its name."""

    gain_term: float
    filter_term: float
    esmo_term: float
    rate: float
    limited_by: str


def theorem2_rate(
    k1: float, k2: float, k3: float, T1: float, T2: float, gamma_esmo: float
) -> Theorem2Rate:
    """Γc for gains k1..k3 [1/s], filter constants T1, T2 [s] and Γ_ESMO [1/s]."""
    terms = {
        "controller gains": 2.0 * (min(k1, k2, k3) - 0.5),
        "DSC filters": 2.0 * (1.0 / max(T1, T2) - 1.0),
        "ESMO (Theorem 1)": float(gamma_esmo),
    }
    name = min(terms, key=terms.get)
    vals = list(terms.values())
    return Theorem2Rate(vals[0], vals[1], vals[2], terms[name], name)
