"""Confidence intervals, correlations and identifiability of a multiple-shooting fit.

The parameters' covariance is the inverse of the Fisher information with the segment
states eliminated (the Schur complement of the Gauss-Newton matrix), times the residual
variance. Two corrections keep it honest:

* the residuals of a dynamic fit are not white (quantisation and model error are
  correlated over many samples); the variance is multiplied by the residual's integrated
  autocorrelation time ``tau = 1 + 2 Σ rho_k`` (the number of samples that carry one
  independent sample's information), computed per channel, the largest used;
* flat directions of the information (small eigenvalues of its correlation-scaled form)
  give huge variances, not a pseudo-inverse's finite nonsense.

A parameter is *identifiable* when its 95 % interval is within ``×/÷ (1 + REL_TOL)`` of
its value and it does not sit at a bound of its search range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehakit.ident.fit import FitResult, Fitter

Z95 = 1.959963984540054
REL_TOL = 0.2
BOUND_TOL = 1e-3  # in ln units
FLAT_EIG = 1e-12  # eigenvalues below this share of the largest count as flat


@dataclass(frozen=True)
class Uncertainty:
    """Covariance of the ln-parameters and what follows from it."""

    names: list[str]
    cov: np.ndarray  # (n, n) of ln-values
    sigma_ln: np.ndarray
    correlations: np.ndarray
    tau: float  # autocorrelation inflation applied
    s2: float  # residual variance factor (≈ 1 after reweighting)
    at_bound: np.ndarray  # bool per parameter
    identifiable: np.ndarray  # bool per parameter
    flat_directions: list[dict]  # {"sigma_ln": .., "weights": {name: w}}
    singular_values: np.ndarray  # of the scaled information, descending

    def ci95(self, ln_values: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """(n, 2) 95 % intervals in physical units, clipped to the search bounds.

        ``ln_values``, ``lo``, ``hi`` are full vectors, one entry per parameter in
        :attr:`names` order (a slice would silently pair one value with every sigma).
        """
        n = len(self.names)
        if not (len(ln_values) == len(lo) == len(hi) == n):
            raise ValueError(
                f"ci95 needs all {n} parameters, got {len(ln_values)} values and "
                f"{len(lo)}/{len(hi)} bounds"
            )
        half = Z95 * self.sigma_ln
        low = np.maximum(ln_values - half, lo)
        high = np.minimum(ln_values + half, hi)
        return np.exp(np.column_stack([low, high]))


def autocorrelation_time(res: np.ndarray, starts: np.ndarray, max_lag: int = 500) -> float:
    """Integrated autocorrelation time of a residual series (within segments).

    Sums the autocorrelation up to the first lag where it falls below 0.05 (or
    ``max_lag``); at least 1.
    """
    x = res - res.mean()
    var = float(np.dot(x, x))
    if var == 0.0:
        return 1.0
    mask = np.ones(len(x), dtype=bool)
    tau = 1.0
    for k in range(1, min(max_lag, len(x) // 4)):
        # Exclude pairs that straddle a segment boundary.
        mask[:] = True
        for s in starts[1:]:
            mask[max(0, s - k) : s] = False
        valid = mask[: len(x) - k]
        rho = float(np.dot(x[:-k][valid], x[k:][valid])) / var * len(x) / max(valid.sum(), 1)
        if rho < 0.05:
            break
        tau += 2.0 * rho
    return tau


def analyse(fitter: Fitter, result: FitResult) -> Uncertainty:
    """Intervals, correlations and identifiability at the end of a fit."""
    prob = fitter.prob
    st = result.state
    names = [p.name for p in prob.params]
    n = len(names)
    A, B, D, _, _ = fitter.blocks(result.ja, result.jb, st.res)
    # Eliminate the segment states with a pseudo-inverse of each small block.
    w, v = np.linalg.eigh(D)
    big = w > FLAT_EIG * np.maximum(w.max(axis=1, keepdims=True), 1e-300)
    inv_w = np.where(big, 1.0 / np.where(big, w, 1.0), 0.0)
    Dplus = np.einsum("sij,sj,skj->sik", v, inv_w, v)
    info = A - np.einsum("sim,smk,sjk->ij", B, Dplus, B)
    info = 0.5 * (info + info.T)
    n_obs = int(prob.mask.sum())
    n_unknown = n + prob.n_segments * prob.n_states
    s2 = 2.0 * st.cost / max(n_obs - n_unknown, 1)
    taus = [
        autocorrelation_time(st.res[prob.mask[:, c] > 0, c], prob.starts)
        for c in range(st.res.shape[1])
        if prob.mask[:, c].any()
    ]
    tau = max(taus) if taus else 1.0
    d = np.sqrt(np.maximum(np.diag(info), 1e-300))
    scaled = info / np.outer(d, d)
    lam, vec = np.linalg.eigh(scaled)
    lam_floor = FLAT_EIG * max(lam.max(), 1e-300)
    lam_safe = np.maximum(lam, lam_floor)
    cov_scaled = (vec / lam_safe) @ vec.T
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        # A parameter without information has d ≈ 0: its variance is infinite.
        cov = s2 * tau * cov_scaled / np.outer(d, d)
        sigma = np.sqrt(np.maximum(np.nan_to_num(np.diag(cov), nan=np.inf), 0.0))
        corr = cov / np.outer(sigma, sigma) if n else np.zeros((0, 0))
    corr = np.clip(np.nan_to_num(corr, nan=0.0, posinf=0.0, neginf=0.0), -1.0, 1.0)
    np.fill_diagonal(corr, 1.0)
    lo, hi = fitter.lo, fitter.hi
    at_bound = (st.ln - lo < BOUND_TOL) | (hi - st.ln < BOUND_TOL)
    ident = (Z95 * sigma <= math.log1p(REL_TOL)) & ~at_bound
    flat = []
    for j in np.argsort(lam):
        # Standard deviation along the direction, in ln units of the scaled problem.
        along = math.sqrt(s2 * tau / lam_safe[j])
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            weights = np.nan_to_num(vec[:, j] / d, nan=0.0, posinf=1e300, neginf=-1e300)
        spread = along * float(np.max(np.abs(weights)))
        weights = weights / np.max(np.abs(weights))
        if Z95 * spread <= math.log1p(REL_TOL):
            continue
        flat.append(
            {
                "sigma_ln": spread,
                "weights": {
                    names[i]: round(float(weights[i]), 3)
                    for i in np.argsort(-np.abs(weights))
                    if abs(weights[i]) >= 0.1
                },
            }
        )
    svals = np.sqrt(np.maximum(np.sort(lam)[::-1], 0.0))
    return Uncertainty(names, cov, sigma, corr, float(tau), float(s2), at_bound, ident, flat, svals)
