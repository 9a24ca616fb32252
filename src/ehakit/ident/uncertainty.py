"""Confidence intervals, correlations and identifiability of a multiple-shooting fit.

Two covariances of the ln-parameters, both from the Gauss-Newton information with the
segment states eliminated (the Schur complement ``H`` of the normal equations):

* **noise-only**: ``s² τ H⁻¹``, the residual variance times the residuals' integrated
  autocorrelation time ``τ = 1 + 2 Σ ρ_k`` (the samples that carry one independent
  sample's information). Right when the model explains the log and only the sensors'
  noise is left;
* **robust** (sandwich, clustered by segment): ``H⁻¹ (Σ_s g_s g_sᵀ) H⁻¹ · S/(S - n)``
  with ``g_s`` segment s's score (its residual's gradient with respect to the
  ln-parameters, its own states eliminated). It asks the data how much each segment
  pulls the parameters, whatever the cause: correlated noise, or an effect the model
  lacks that pulls different stretches of the log differently (Huber-White; Liang-Zeger
  for clusters). Segments are the natural clusters: each starts from its own fitted
  state, so the residuals of two segments share no state error.

Neither covers a model error that pulls every segment the same way: that is what the
model-adequacy check (:mod:`ehakit.ident.adequacy`) is for.

Flat directions of the information (small eigenvalues of its correlation-scaled form) get
huge variances, not a pseudo-inverse's finite nonsense. A parameter is *identifiable*
when the wider of its two 95 % intervals is within ``×/÷ (1 + REL_TOL)`` of its value
and it does not end at a bound of its search range.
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
LN_TOL = math.log1p(REL_TOL)


@dataclass(frozen=True)
class Uncertainty:
    """Covariances of the ln-parameters and what follows from them."""

    names: list[str]
    cov: np.ndarray  # (n, n) noise-only, of ln-values
    sigma_ln: np.ndarray  # noise-only
    cov_robust: np.ndarray  # (n, n) sandwich
    sigma_robust: np.ndarray
    correlations: np.ndarray  # of the wider covariance
    tau: float  # autocorrelation inflation applied to the noise-only covariance
    s2: float  # residual variance factor (≈ 1 after reweighting)
    at_bound: np.ndarray  # bool per parameter
    identifiable: np.ndarray  # bool per parameter
    flat_directions: list[dict]  # {"sigma_ln": .., "weights": {name: w}}
    singular_values: np.ndarray  # of the scaled information, descending

    @property
    def sigma_used(self) -> np.ndarray:
        """The wider of the two σ per parameter (what identifiability is judged on)."""
        return np.maximum(self.sigma_ln, self.sigma_robust)

    def ci95(
        self, ln_values: np.ndarray, lo: np.ndarray, hi: np.ndarray, robust: bool = False
    ) -> np.ndarray:
        """(n, 2) 95 % intervals in physical units, clipped to the search bounds.

        ``ln_values``, ``lo``, ``hi`` are full vectors, one entry per parameter in
        :attr:`names` order (a slice would silently pair one value with every sigma).
        ``robust`` selects the sandwich intervals.
        """
        n = len(self.names)
        if not (len(ln_values) == len(lo) == len(hi) == n):
            raise ValueError(
                f"ci95 needs all {n} parameters, got {len(ln_values)} values and "
                f"{len(lo)}/{len(hi)} bounds"
            )
        half = Z95 * (self.sigma_robust if robust else self.sigma_ln)
        low = np.maximum(ln_values - half, lo)
        high = np.minimum(ln_values + half, hi)
        return np.exp(np.column_stack([low, high]))

    def combinations(self, among: list[str]) -> list[dict]:
        """Combinations of the parameters ``among`` (ln-linear: ∏ p_i^w_i) that the
        information determines to within ×/÷ (1 + REL_TOL) at 95 % although some of them
        are not determined one by one: eigen-directions of their block of the wider
        covariance, weights scaled so the largest is 1."""
        idx = [self.names.index(n) for n in among if n in self.names]
        if len(idx) < 2:
            return []
        scale = np.where(self.sigma_ln > 0, self.sigma_used / np.maximum(self.sigma_ln, 1e-300), 1)
        with np.errstate(invalid="ignore"):  # a flat direction's inf × 0: not finite, below
            cov = self.cov * np.outer(scale, scale)
        block = cov[np.ix_(idx, idx)]
        if not np.all(np.isfinite(block)):
            return []
        lam, vec = np.linalg.eigh(0.5 * (block + block.T))
        found = []
        for j in np.argsort(lam):
            v = vec[:, j]
            top = float(np.max(np.abs(v)))
            weights = v / top
            if np.count_nonzero(np.abs(weights) >= 0.1) < 2:
                continue
            sigma = math.sqrt(max(lam[j], 0.0)) / top
            if Z95 * sigma > LN_TOL:
                continue
            found.append(
                {
                    "weights": {
                        self.names[idx[i]]: round(float(weights[i]), 3)
                        for i in np.argsort(-np.abs(weights))
                        if abs(weights[i]) >= 0.1
                    },
                    "sigma_ln": sigma,
                }
            )
        return found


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


def segment_scores(fitter: Fitter, result: FitResult, Dplus: np.ndarray, B: np.ndarray):
    """Each segment's score (S, n): d(segment cost)/d ln-parameters with its own states
    eliminated (g_s = Ja_sᵀ r_s - B_s D_s⁺ Jb_sᵀ r_s)."""
    prob = fitter.prob
    st = result.state
    ga = np.add.reduceat(np.einsum("ikc,kc->ki", result.ja, st.res), prob.starts, axis=0)
    _, gb = fitter.state_blocks(result.jb, st)
    return ga - np.einsum("sim,smk,sk->si", B, Dplus, gb)


def information(fitter: Fitter, ja, jb, st) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Gauss-Newton information of the ln-parameters with the segment states
    eliminated (Schur complement; each small state block pseudo-inverted), with the
    blocks it came from: (H (n, n), B (S, n, m), D⁺ (S, m, m))."""
    A, B, D, _, _ = fitter.blocks(ja, jb, st)
    # Pseudo-invert each block in its diagonally scaled form: the states' units differ by
    # 20 orders of magnitude (rad against Pa), and unscaled the eigenvalue cut would drop
    # the pressure directions, treating them as known and the parameters as better
    # determined than they are (measured: an angle-only log's air fraction ±2 % where it
    # was 35 % off).
    d = np.sqrt(np.maximum(np.einsum("sii->si", D), 1e-300))
    w, v = np.linalg.eigh(D / (d[:, :, None] * d[:, None, :]))
    big = w > FLAT_EIG * np.maximum(w.max(axis=1, keepdims=True), 1e-300)
    inv_w = np.where(big, 1.0 / np.where(big, w, 1.0), 0.0)
    Dplus = np.einsum("sij,sj,skj->sik", v, inv_w, v) / (d[:, :, None] * d[:, None, :])
    info = A - np.einsum("sim,smk,sjk->ij", B, Dplus, B)
    return 0.5 * (info + info.T), B, Dplus


def inverse(info: np.ndarray) -> np.ndarray:
    """The covariance an information gives, flat directions floored (not pseudo-inverted:
    a parameter without information gets an infinite variance)."""
    d = np.sqrt(np.maximum(np.diag(info), 1e-300))
    lam, vec = np.linalg.eigh(info / np.outer(d, d))
    lam_safe = np.maximum(lam, FLAT_EIG * max(lam.max(), 1e-300) if len(lam) else 1.0)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        return ((vec / lam_safe) @ vec.T) / np.outer(d, d)


def analyse(fitter: Fitter, result: FitResult) -> Uncertainty:
    """Intervals, correlations and identifiability at the end of a fit."""
    prob = fitter.prob
    st = result.state
    names = [p.name for p in prob.params]
    n = len(names)
    info, B, Dplus = information(fitter, result.ja, result.jb, st)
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
    lam_floor = FLAT_EIG * max(lam.max(), 1e-300) if n else 1.0
    lam_safe = np.maximum(lam, lam_floor)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        # A parameter without information has d ≈ 0: its variance is infinite.
        hinv = inverse(info)
        cov = s2 * tau * hinv
        sigma = np.sqrt(np.maximum(np.nan_to_num(np.diag(cov), nan=np.inf), 0.0))
        g = segment_scores(fitter, result, Dplus, B)
        S = prob.n_segments
        meat = g.T @ g * (S / max(S - n, 1))
        cov_rob = hinv @ meat @ hinv
        sigma_rob = np.sqrt(np.maximum(np.nan_to_num(np.diag(cov_rob), nan=np.inf), 0.0))
        sigma_rob = np.where(np.isfinite(sigma), sigma_rob, np.inf)
        wide = np.maximum(sigma, sigma_rob)
        scale = np.where(sigma > 0, wide / np.where(sigma > 0, sigma, 1.0), 1.0)
        corr = cov * np.outer(scale, scale) / np.outer(wide, wide) if n else np.zeros((0, 0))
    corr = np.clip(np.nan_to_num(corr, nan=0.0, posinf=0.0, neginf=0.0), -1.0, 1.0)
    np.fill_diagonal(corr, 1.0)
    lo, hi = fitter.lo, fitter.hi
    at_bound = (st.ln - lo < BOUND_TOL) | (hi - st.ln < BOUND_TOL)
    ident = (Z95 * wide <= LN_TOL) & ~at_bound
    flat = []
    for j in np.argsort(lam):
        # Standard deviation along the direction, in ln units of the scaled problem.
        along = math.sqrt(s2 * tau / lam_safe[j])
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
            weights = np.nan_to_num(vec[:, j] / d, nan=0.0, posinf=1e300, neginf=-1e300)
        spread = along * float(np.max(np.abs(weights)))
        weights = weights / np.max(np.abs(weights))
        if Z95 * spread <= LN_TOL:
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
    return Uncertainty(
        names, cov, sigma, cov_rob, sigma_rob, corr, float(tau), float(s2), at_bound, ident,
        flat, svals,
    )  # fmt: skip
