"""The tanh-smoothed ESMO inside its boundary layer: a linear error system.

With v = η tanh(x~1/ε) and |x~1| small against ε, v = L x~1 with the fast gain L = η/ε
[1/s]. Linearising f1 and f2 about the estimate, the error x~ = x - x^ obeys

    x~' = M x~ + [0, d1, 0, h2],   M = [[-L,       1,  0,  0],
                                       [-3 ω L,   a1, 1,  0],
                                       [-3 ω² L,  b2, b3, 1],
                                       [-ω³ L,    0,  0,  0]]

with the design model's slopes a1 = f1'(x^2) [1/s], b2 = ∂f2/∂x2 = -Kb Da²/Ja [1/s²],
b3 = ∂f2/∂x3 = -Kb Ct [1/s]. With the slopes set to zero ("reduced model") the
characteristic polynomial is s⁴ + L (s + ω)³, Hurwitz exactly for L > 9ω/8 (Routh).
M is also the Jacobian of the observer's own right-hand side, so the update ehakit runs,
``substeps`` forward-Euler steps of h = Ts/substeps with y and u held, has the Jacobian
(I + h M)^substeps; its poles are (1 + h λ(M))^substeps and it is stable iff
|1 + h λ| < 1 for every eigenvalue λ of M.

Off the centre of the layer the local gain is L sech²(x~1/ε) < L; the error system stays
stable while that exceeds the smallest stable L (:func:`linear_layer_width`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehakit.analysis.envelope import Envelope
from ehakit.model import f1, f2, pack_model
from ehakit.observers.esmo import error_matrix as esmo_error_matrix
from ehakit.params.rig import ModelParams


@dataclass(frozen=True)
class Slopes:
    """Linearised design-model slopes at one point: a1 [1/s], b2 [1/s²], b3 [1/s].

    ``x1`` [rad] and ``x2`` [rad/s] say where they were taken (NaN for the reduced model).
    """

    a1: float = 0.0
    b2: float = 0.0
    b3: float = 0.0
    x1: float = math.nan
    x2: float = math.nan


REDUCED = Slopes()


def model_slopes(model: ModelParams, x1: float, x2: float, dv: float = 1e-7) -> Slopes:
    """Slopes of ``ehakit.model`` f1, f2 at angle ``x1`` [rad], speed ``x2`` [rad/s]
    (central differences; f2 is affine in x2 and x3, so the step size hardly matters)."""
    m = pack_model(model)
    a1 = (f1(m, x2 + dv) - f1(m, x2 - dv)) / (2 * dv)
    b2 = (f2(m, x1, x2 + 1e-3, 0.0) - f2(m, x1, x2 - 1e-3, 0.0)) / 2e-3
    b3 = (f2(m, x1, x2, 1.0) - f2(m, x1, x2, -1.0)) / 2.0
    return Slopes(float(a1), float(b2), float(b3), float(x1), float(x2))


def error_matrix(omega: float, L: float, s: Slopes = REDUCED) -> np.ndarray:
    """M of the module docstring for bandwidth ``omega`` [rad/s] and fast gain ``L`` [1/s]
    (the observer's own declaration, :func:`ehakit.observers.esmo.error_matrix`)."""
    return esmo_error_matrix(omega, L, s.a1, s.b2, s.b3)


def continuous_poles(omega: float, L: float, s: Slopes = REDUCED) -> np.ndarray:
    """Eigenvalues of M [1/s], sorted by real part (largest first)."""
    ev = np.linalg.eigvals(error_matrix(omega, L, s))
    return ev[np.argsort(-ev.real)]


def discrete_matrix(omega: float, L: float, ts: float, substeps: int, s: Slopes = REDUCED):
    """(I + h M)^substeps, h = ts/substeps: the Jacobian of one ESMO sample update."""
    h = ts / substeps
    return np.linalg.matrix_power(np.eye(4) + h * error_matrix(omega, L, s), int(substeps))


def discrete_poles(
    omega: float, L: float, ts: float, substeps: int, s: Slopes = REDUCED
) -> np.ndarray:
    """Poles of one sample update (z-plane), sorted by modulus (largest first)."""
    ev = np.linalg.eigvals(discrete_matrix(omega, L, ts, substeps, s))
    return ev[np.argsort(-np.abs(ev))]


def _stable_many(omega: float, Ls: np.ndarray, s: Slopes, ts: float | None, substeps: int):
    """Stability of the error system for each fast gain in ``Ls`` (one batched eig call)."""
    w = omega
    Ls = np.asarray(Ls, dtype=float)
    M = np.zeros((Ls.size, 4, 4))
    M[:, 0, 0] = -Ls
    M[:, 1, 0] = -3.0 * w * Ls
    M[:, 2, 0] = -3.0 * w * w * Ls
    M[:, 3, 0] = -(w**3) * Ls
    M[:, 0, 1] = M[:, 1, 2] = M[:, 2, 3] = 1.0
    M[:, 1, 1], M[:, 2, 1], M[:, 2, 2] = s.a1, s.b2, s.b3
    lam = np.linalg.eigvals(M)
    if ts is None:
        return np.all(lam.real < 0, axis=1)
    return np.all(np.abs(1.0 + (ts / substeps) * lam) < 1.0, axis=1)


def is_stable(
    omega: float, L: float, s: Slopes = REDUCED, ts: float | None = None, substeps: int = 1
) -> bool:
    """Continuous (``ts`` None) or discrete stability of the boundary-layer error system."""
    return bool(_stable_many(omega, np.array([L]), s, ts, substeps)[0])


def max_stable_sample_time(omega: float, L: float, substeps: int, s: Slopes = REDUCED) -> float:
    """Largest Ts [s] with |1 + (Ts/substeps) λ| < 1 for all λ(M): substeps · min(-2Re λ/|λ|²).

    0 if M itself is unstable (no sampling time helps).
    """
    lam = np.linalg.eigvals(error_matrix(omega, L, s))
    if np.any(lam.real >= 0):
        return 0.0
    return float(substeps * np.min(-2.0 * lam.real / np.abs(lam) ** 2))


def stable_L_interval(
    omega: float,
    s: Slopes = REDUCED,
    ts: float | None = None,
    substeps: int = 1,
    L_range: tuple[float, float] = (1e-2, 1e9),
) -> tuple[float, float]:
    """(L_min, L_max) [1/s]: the interval of fast gains with a stable error system.

    Continuous time (``ts`` None): L_max is inf. Discrete: forward Euler bounds L from
    above too (roughly L < 2 substeps/Ts). Found on a log grid, edges bisected to 1e-9
    relative. Returns (nan, nan) if no L in ``L_range`` is stable.
    """
    grid = np.geomspace(*L_range, 241)
    ok = _stable_many(omega, grid, s, ts, substeps)
    if not ok.any():
        return math.nan, math.nan
    i0 = int(np.argmax(ok))
    i1 = len(ok) - 1 - int(np.argmax(ok[::-1]))

    def edge(a: float, b: float, stable_at_b: bool) -> float:
        for _ in range(100):
            mid = math.sqrt(a * b)
            if is_stable(omega, mid, s, ts, substeps) == stable_at_b:
                b = mid
            else:
                a = mid
            if abs(math.log(b / a)) < 1e-9:
                break
        return b

    lo = grid[0] if i0 == 0 else edge(grid[i0 - 1], grid[i0], True)
    if i1 == len(grid) - 1:
        hi = math.inf if ts is None else grid[-1]
    else:
        hi = edge(grid[i1 + 1], grid[i1], True)
    return float(lo), float(hi)


def linear_layer_width(eps: float, L: float, L_min: float) -> float:
    """Largest |x~1| [rad] at which the local gain L sech²(x~1/ε) still exceeds ``L_min``."""
    if L_min >= L:
        return 0.0
    return float(eps * math.acosh(math.sqrt(L / L_min)))


def envelope_slopes(
    model: ModelParams, envelope: Envelope, n_speed: int = 161, n_angle: int = 3
) -> list[Slopes]:
    """Slopes on a grid over the envelope: speeds dense near zero (where f1' changes
    fastest), the angle ends and middle."""
    vmax = max(abs(envelope.omega[0]), abs(envelope.omega[1]))
    half = np.geomspace(1e-4, vmax, n_speed // 2)
    speeds = np.concatenate([-half[::-1], [0.0], half])
    angles = np.linspace(envelope.theta[0], envelope.theta[1], n_angle)
    return [model_slopes(model, float(a), float(v)) for a in angles for v in speeds]


@dataclass(frozen=True)
class BoundaryLayerReport:
    """The boundary-layer analysis for one ESMO setting.

    ``omega`` [rad/s], ``eta`` [rad/s], ``eps`` [rad], ``L`` = η/ε [1/s], ``ts`` [s],
    ``substeps``. ``*_reduced``: slopes zero (s⁴ + L(s+ω)³). ``*_worst``: worst case over
    the envelope's slopes (``worst_L_at`` / ``worst_ts_at`` say where). ``L_min_*`` is the
    smallest stable L in continuous time, ``L_interval_discrete_*`` the stable L range of the
    actual discrete update at ``ts``, ``ts_max_*`` the largest stable Ts at this L.
    """

    omega: float
    eta: float
    eps: float
    L: float
    ts: float
    substeps: int
    poles_reduced: np.ndarray
    zpoles_reduced: np.ndarray
    L_min_reduced: float
    L_interval_discrete_reduced: tuple[float, float]
    ts_max_reduced: float
    poles_rest: np.ndarray
    zpoles_rest: np.ndarray
    rest: Slopes
    L_min_worst: float
    worst_L_at: Slopes
    L_interval_discrete_worst: tuple[float, float]
    ts_max_worst: float
    worst_ts_at: Slopes
    layer_width: float


def boundary_layer_report(
    omega: float,
    eta: float,
    eps: float,
    ts: float,
    substeps: int,
    model: ModelParams,
    envelope: Envelope,
) -> BoundaryLayerReport:
    """Analyse the ESMO (``omega``, ``eta``, ``eps``, ``substeps``) at sampling time ``ts``."""
    L = eta / eps
    grid = envelope_slopes(model, envelope)
    mid = 0.5 * (envelope.theta[0] + envelope.theta[1])
    rest = model_slopes(model, mid, 0.0)
    lmins = [stable_L_interval(omega, s)[0] for s in grid]
    iw = int(np.nanargmax(lmins))
    tsmax = [max_stable_sample_time(omega, L, substeps, s) for s in grid]
    it = int(np.argmin(tsmax))
    disc = [stable_L_interval(omega, s, ts, substeps) for s in grid]
    worst_interval = (max(d[0] for d in disc), min(d[1] for d in disc))
    return BoundaryLayerReport(
        omega=omega,
        eta=eta,
        eps=eps,
        L=L,
        ts=ts,
        substeps=int(substeps),
        poles_reduced=continuous_poles(omega, L),
        zpoles_reduced=discrete_poles(omega, L, ts, substeps),
        L_min_reduced=stable_L_interval(omega)[0],
        L_interval_discrete_reduced=stable_L_interval(omega, REDUCED, ts, substeps),
        ts_max_reduced=max_stable_sample_time(omega, L, substeps),
        poles_rest=continuous_poles(omega, L, rest),
        zpoles_rest=discrete_poles(omega, L, ts, substeps, rest),
        rest=rest,
        L_min_worst=float(lmins[iw]),
        worst_L_at=grid[iw],
        L_interval_discrete_worst=worst_interval,
        ts_max_worst=float(tsmax[it]),
        worst_ts_at=grid[it],
        layer_width=linear_layer_width(eps, L, float(lmins[iw])),
    )
