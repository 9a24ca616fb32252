"""Theorem 1 of the paper as numbers: A, P, Lipschitz constants, Γ_ESMO(ω), Π_ESMO(ω).

In sliding mode (x~1 = 0) the ESMO's reduced error, scaled as
ε = [x~2, x~3/ω, x~e/ω²] (the paper prints x~e/ω; only ω² makes A constant), obeys

    ε' = ω A ε + B (f~1 + d1) + C f~2/ω + D h2/ω²,
    A = [[-3, 1, 0], [-3, 0, 1], [-1, 0, 0]],  B, C, D = e1, e2, e3,

with f~1 = f1(x2) - f1(x^2), f~2 = f2(x1, x2, x3) - f2(x1, x^2, x^3). A's characteristic
polynomial is (s + 1)³. For Q > 0, P solves Aᵀ P + P A = -2 Q, and V = ½ εᵀ P ε.

Re-derivation used here (the extracted text is garbled; every step is stated):

* Young's inequality on the four cross terms costs 4 · ½ εᵀε = 2 ‖ε‖²;
* |f~1| <= C1 |x~2| <= C1 ‖ε‖;  |f~2| <= C2 |x~2| + C3 |x~3| <= (C2 + C3 ω) ‖ε‖,
  with C1 = sup|f1'|, C2 = sup|∂f2/∂x2|, C3 = sup|∂f2/∂x3| over the envelope;
* λ1 = ‖PB‖², λ2 = ‖PC‖², λ3 = ‖PD‖², |d1| <= δ1, |h2| <= γ2;
* λmin, λmax are the smallest and largest eigenvalues (the paper's text swaps the words).

Then V' <= -c ‖ε‖² + Π with

    c(ω) = ω λmin(Q) - 2 - ½ λ1 C1² - ½ λ2 (C2/ω + C3)²
    Π(ω) = ½ λ1 δ1² + ½ λ3 γ2² / ω⁴

and, since ‖ε‖² >= 2V/λmax(P), V' <= -Γ V + Π with Γ(ω) = 2 c(ω) / λmax(P) (the paper
drops the 2). For Γ > 0: limsup V <= Π/Γ and ‖ε‖ <= sqrt(2 Π / (Γ λmin(P))), so
|x~2| <= ‖ε‖, |x~3| <= ω ‖ε‖, |x~e| <= ω² ‖ε‖.

Scaling Q by s changes the result (the "-2" from Young's inequality does not scale), so
:func:`optimal_q_scale` gives the s that maximises Γ at a given ω.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize

from ehakit.analysis.envelope import DisturbanceBounds, Envelope
from ehakit.model import f1, f2, pack_model
from ehakit.params.rig import ModelParams

A = np.array([[-3.0, 1.0, 0.0], [-3.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
B = np.array([1.0, 0.0, 0.0])
C = np.array([0.0, 1.0, 0.0])
D = np.array([0.0, 0.0, 1.0])


def lyapunov_p(Q: np.ndarray | None = None) -> np.ndarray:
    """P solving Aᵀ P + P A = -2 Q (dimensionless); Q defaults to the identity."""
    Q = np.eye(3) if Q is None else np.asarray(Q, dtype=float)
    P = scipy.linalg.solve_continuous_lyapunov(A.T, -2.0 * Q)
    return 0.5 * (P + P.T)


@dataclass(frozen=True)
class Lipschitz:
    """Lipschitz constants of the design model over an :class:`Envelope`.

    ``C1`` = sup|df1/dx2| [1/s], ``C2`` = sup|∂f2/∂x2| [1/s²], ``C3`` = sup|∂f2/∂x3| [1/s],
    ``C_x1`` = sup|∂f2/∂x1| [1/s³] (the paper assumes it; Theorem 1 does not use it, since
    f2 is evaluated at the measured x1 in both terms of f~2). ``C1_at`` is the speed [rad/s]
    where |f1'| peaks. ``f1_slope_range`` is (min, max) of f1' [1/s]: the friction slope is
    stabilising (negative) at standstill and positive on the Stribeck branch.
    """

    C1: float
    C2: float
    C3: float
    C_x1: float
    C1_at: float
    f1_slope_range: tuple[float, float]
    envelope: Envelope


def lipschitz_constants(
    model: ModelParams, envelope: Envelope, n_speed: int = 40001, n_angle: int = 201
) -> Lipschitz:
    """Estimate the constants from difference quotients of ``ehakit.model`` on a grid.

    The speed grid (``n_speed`` points) must resolve tanh(τ1 v): with the default it is
    finer than 1e-4 rad/s over ±2 rad/s. f2 is affine in (x2, x3), so its slopes depend on
    x1 only; they are taken at ``n_angle`` angles, at the envelope's corners in x2 and x3.
    """
    m = pack_model(model)
    v = np.linspace(envelope.omega[0], envelope.omega[1], n_speed)
    if not (v[0] <= 0.0 <= v[-1]):
        v = np.sort(np.append(v, 0.0))
    fv = np.array([f1(m, float(x)) for x in v])
    slopes = np.diff(fv) / np.diff(v)
    i = int(np.argmax(np.abs(slopes)))
    th = np.linspace(envelope.theta[0], envelope.theta[1], n_angle)
    c2 = c3 = cx1 = 0.0
    for x1 in th:
        for x2 in envelope.omega:
            for x3 in envelope.x3:
                dx2, dx3 = 1e-3, 1.0
                c2 = max(c2, abs(f2(m, x1, x2 + dx2, x3) - f2(m, x1, x2 - dx2, x3)) / (2 * dx2))
                c3 = max(c3, abs(f2(m, x1, x2, x3 + dx3) - f2(m, x1, x2, x3 - dx3)) / (2 * dx3))
    for x1a, x1b in itertools.pairwise(th):
        for x2 in envelope.omega:
            for x3 in envelope.x3:
                cx1 = max(cx1, abs(f2(m, x1b, x2, x3) - f2(m, x1a, x2, x3)) / (x1b - x1a))
    return Lipschitz(
        C1=float(abs(slopes[i])),
        C2=float(c2),
        C3=float(c3),
        C_x1=float(cx1),
        C1_at=float(0.5 * (v[i] + v[i + 1])),
        f1_slope_range=(float(slopes.min()), float(slopes.max())),
        envelope=envelope,
    )


@dataclass(frozen=True)
class Theorem1:
    """Γ_ESMO, Π_ESMO and the ultimate bounds on a grid of ω (arrays over ``omega``).

    Every component of ε is in rad/s, so V is in (rad/s)². ``Gamma`` [1/s], ``Pi``
    [(rad/s)²/s], ``bound_V`` = Π/Γ [(rad/s)²], ``bound_eps`` = sqrt(2Π/(Γ λmin P)) [rad/s],
    ``bound_x2`` [rad/s], ``bound_x3`` [rad/s²],
    ``bound_xe`` [rad/s³]; bounds are NaN where Γ <= 0 (the theorem then says nothing).
    ``omega_positive`` lists the (low, high) intervals of ω where Γ > 0.
    """

    omega: np.ndarray
    Q: np.ndarray
    P: np.ndarray
    lambdas: tuple[float, float, float]
    c: np.ndarray
    Gamma: np.ndarray
    Pi: np.ndarray
    bound_V: np.ndarray
    bound_eps: np.ndarray
    bound_x2: np.ndarray
    bound_x3: np.ndarray
    bound_xe: np.ndarray
    omega_positive: tuple[tuple[float, float], ...]
    lipschitz: Lipschitz
    delta1: float
    gamma2: float


def _lambdas(P: np.ndarray) -> tuple[float, float, float]:
    return tuple(float(np.linalg.norm(P @ e) ** 2) for e in (B, C, D))  # type: ignore[return-value]


def gamma_of(omega, Q: np.ndarray, lip: Lipschitz) -> np.ndarray:
    """Γ_ESMO(ω) [1/s] for weight ``Q`` (vectorised over ``omega`` [rad/s])."""
    w = np.asarray(omega, dtype=float)
    P = lyapunov_p(Q)
    l1, l2, _ = _lambdas(P)
    qmin = float(np.linalg.eigvalsh(Q).min())
    c = w * qmin - 2.0 - 0.5 * l1 * lip.C1**2 - 0.5 * l2 * (lip.C2 / w + lip.C3) ** 2
    return 2.0 * c / float(np.linalg.eigvalsh(P).max())


def optimal_q_scale(omega: float, lip: Lipschitz, Q: np.ndarray | None = None) -> float:
    """The s > 0 maximising Γ(ω) for weight s·Q [-].

    With P, λi for Q: Γ(s) ∝ ω λmin(Q) - 2/s - s K, K = ½ λ1 C1² + ½ λ2 (C2/ω + C3)²,
    so s* = sqrt(2/K).
    """
    Q = np.eye(3) if Q is None else np.asarray(Q, dtype=float)
    l1, l2, _ = _lambdas(lyapunov_p(Q))
    K = 0.5 * l1 * lip.C1**2 + 0.5 * l2 * (lip.C2 / omega + lip.C3) ** 2
    return math.sqrt(2.0 / K)


def positive_intervals(
    omega_lo: float, omega_hi: float, gamma, n: int = 2001
) -> tuple[tuple[float, float], ...]:
    """Intervals of ω in [omega_lo, omega_hi] [rad/s] where ``gamma(ω) > 0`` (log grid,
    edges refined with Brent's method to 1e-10 relative). ``gamma`` must accept arrays."""
    w = np.geomspace(omega_lo, omega_hi, n)
    g = np.asarray(gamma(w), dtype=float)
    out = []
    start = w[0] if g[0] > 0 else None
    for i in range(1, n):
        if (g[i - 1] > 0) != (g[i] > 0):
            edge = scipy.optimize.brentq(lambda x: float(gamma(x)), w[i - 1], w[i], rtol=1e-10)
            if g[i] > 0:
                start = edge
            else:
                out.append((float(start), float(edge)))
                start = None
    if start is not None:
        out.append((float(start), math.inf if g[-1] > 0 else float(w[-1])))
    return tuple(out)


def theorem1_bounds(
    omega: np.ndarray,
    lip: Lipschitz,
    dist: DisturbanceBounds | tuple[float, float],
    Q: np.ndarray | None = None,
) -> Theorem1:
    """Evaluate Theorem 1 on the ω grid ``omega`` [rad/s] for weight ``Q`` (default I).

    ``dist`` gives δ1 [rad/s²] and γ2 [rad/s⁴], measured (:class:`DisturbanceBounds`) or
    as a pair. The Γ > 0 range is searched over 1e-2 .. 1e12 rad/s.
    """
    Q = np.eye(3) if Q is None else np.asarray(Q, dtype=float)
    delta1, gamma2 = (dist.delta1, dist.gamma2) if hasattr(dist, "delta1") else dist
    w = np.asarray(omega, dtype=float)
    P = lyapunov_p(Q)
    l1, l2, l3 = _lambdas(P)
    ev = np.linalg.eigvalsh(P)
    gam = gamma_of(w, Q, lip)
    c = 0.5 * gam * ev.max()
    pi = 0.5 * l1 * delta1**2 + 0.5 * l3 * gamma2**2 / w**4
    with np.errstate(invalid="ignore", divide="ignore"):
        bv = np.where(gam > 0, pi / gam, np.nan)
        be = np.sqrt(2.0 * bv / ev.min())
    return Theorem1(
        omega=w,
        Q=Q,
        P=P,
        lambdas=(l1, l2, l3),
        c=c,
        Gamma=gam,
        Pi=pi,
        bound_V=bv,
        bound_eps=be,
        bound_x2=be,
        bound_x3=w * be,
        bound_xe=w**2 * be,
        omega_positive=positive_intervals(1e-2, 1e12, lambda x: gamma_of(x, Q, lip)),
        lipschitz=lip,
        delta1=float(delta1),
        gamma2=float(gamma2),
    )


def gamma_optimal_q(omega, lip: Lipschitz, Q: np.ndarray | None = None) -> np.ndarray:
    """Γ_ESMO(ω) [1/s] with the weight s*(ω)·Q of :func:`optimal_q_scale` (vectorised):
    2 (ω λmin(Q) - 2 sqrt(2K)) / λmax(P), P and λi for Q."""
    Q = np.eye(3) if Q is None else np.asarray(Q, dtype=float)
    w = np.asarray(omega, dtype=float)
    P = lyapunov_p(Q)
    l1, l2, _ = _lambdas(P)
    K = 0.5 * l1 * lip.C1**2 + 0.5 * l2 * (lip.C2 / w + lip.C3) ** 2
    qmin = float(np.linalg.eigvalsh(Q).min())
    return 2.0 * (w * qmin - 2.0 * np.sqrt(2.0 * K)) / float(np.linalg.eigvalsh(P).max())


def omega_threshold_optimal_q(lip: Lipschitz) -> float:
    """Smallest ω [rad/s] with Γ > 0 for *some* scalar weight s·I: ω² = 8 K(ω)."""
    edges = positive_intervals(1e-2, 1e12, lambda w: gamma_optimal_q(w, lip))
    return edges[0][0] if edges else math.inf


def steady_error_constant_d1(omega: float, d1: float) -> np.ndarray:
    """ε the linear reduced error settles to under a constant d1 [rad/s²], f~ = h2 = 0.

    ε = -A⁻¹ B d1 / ω = [0, -d1/ω, 0]: x~3 = -d1 whatever ω (the ESMO has no d1 state),
    i.e. ‖ε‖ falls as 1/ω, not as the 1/sqrt(ω) of the Lyapunov bound.
    """
    return -np.linalg.solve(A, B) * d1 / omega
