"""Weighted bands and probabilities over an ensemble of rigs (numpy only).

Every function takes one value per member and the members' weights (>= 0; normalised
here). A member whose value is NaN (its run diverged) carries no value: bands are taken
over the members with a value, with their weights renormalised, and the share of weight
without one is reported beside.

Quantiles use the weighted midpoint rule: sorted values ``v_i`` with normalised weights
``w_i`` sit at cumulative positions ``c_i = sum(w_<i) + w_i / 2`` and the quantile at ``q``
interpolates linearly between them (clamped at the ends). With equal weights this is
Hazen's definition (numpy's ``method="hazen"``); members that all carry one value give a
zero-width band at that value.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: The band's edges: the 5 % and 95 % weighted quantiles, and the median.
LOW, MEDIAN, HIGH = 0.05, 0.5, 0.95


def _clean(values, weights) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(values, dtype=float).ravel()
    w = np.asarray(weights, dtype=float).ravel()
    if v.shape != w.shape:
        raise ValueError(f"{v.size} values but {w.size} weights")
    if (w < 0).any() or not np.isfinite(w).all():
        raise ValueError("weights must be finite and >= 0")
    keep = np.isfinite(v) & (w > 0)
    return v[keep], w[keep]


def weighted_quantile(values, weights, q) -> np.ndarray | float:
    """Weighted quantile(s) ``q`` in [0, 1] of ``values`` (midpoint rule; NaN values
    dropped). NaN if no member has a value."""
    v, w = _clean(values, weights)
    qs = np.asarray(q, dtype=float)
    if v.size == 0:
        return np.full(qs.shape, np.nan) if qs.ndim else float("nan")
    order = np.argsort(v, kind="stable")
    v, w = v[order], w[order] / w.sum()
    positions = np.cumsum(w) - w / 2
    out = np.interp(qs, positions, v)
    return out if qs.ndim else float(out)


def quantile_of(values, weights, x: float) -> float:
    """Where ``x`` falls among the members: the weight of members below it plus half the
    weight of those equal to it (0: below every member, 1: above every member)."""
    v, w = _clean(values, weights)
    if v.size == 0 or not np.isfinite(x):
        return float("nan")
    w = w / w.sum()
    return float(w[v < x].sum() + 0.5 * w[v == x].sum())


@dataclass(frozen=True)
class Band:
    """One cell over the ensemble: the weighted 5-95 % band and median of a value, the share
    of weight whose run gave no value (diverged), and where a reference (the paper's
    value) falls: its weighted quantile and ``position`` ("inside", "below", "above" the
    band; "" without a reference)."""

    low: float
    median: float
    high: float
    missing: float
    reference: float | None = None
    reference_quantile: float | None = None
    position: str = ""

    def to_dict(self) -> dict:
        """The band as results.json holds it (``None`` for a number no member gave)."""
        return {
            "low": finite_or_none(self.low),
            "median": finite_or_none(self.median),
            "high": finite_or_none(self.high),
            "missing_share": finite_or_none(self.missing),
            "paper": self.reference,
            "paper_quantile": finite_or_none(self.reference_quantile),
            "paper_position": self.position,
        }


def finite_or_none(value) -> float | None:
    """``float(value)``, or ``None`` for a missing or non-finite number."""
    if value is None:
        return None
    value = float(value)
    return value if np.isfinite(value) else None


def band(values, weights, reference: float | None = None) -> Band:
    """The :class:`Band` of ``values`` over members with ``weights``, with ``reference``
    placed in it."""
    v = np.asarray(values, dtype=float)
    w = np.asarray(weights, dtype=float)
    total = w.sum()
    missing = float(w[~np.isfinite(v)].sum() / total) if total > 0 else float("nan")
    low, median, high = weighted_quantile(v, w, [LOW, MEDIAN, HIGH])
    if reference is None or not np.isfinite(low):
        return Band(float(low), float(median), float(high), missing, reference)
    ref = float(reference)
    position = "below" if ref < low else "above" if ref > high else "inside"
    return Band(
        float(low), float(median), float(high), missing, ref, quantile_of(v, w, ref), position
    )


def lowest_probability(values, weights) -> np.ndarray:
    """P(each column is the lowest): ``values`` is (members, candidates); a member's win is
    shared equally among tied candidates; NaN (a diverged run) never wins; a member with
    no value at all is left out. Returns one probability per candidate (NaN if no member
    counts)."""
    v = np.asarray(values, dtype=float)
    w = np.asarray(weights, dtype=float)
    if v.ndim != 2 or v.shape[0] != w.size:
        raise ValueError(f"values must be (members, candidates); got {v.shape} for {w.size}")
    finite = np.isfinite(v)
    counts = finite.any(axis=1) & (w > 0)
    if not counts.any():
        return np.full(v.shape[1], np.nan)
    filled = np.where(finite, v, np.inf)[counts]
    wins = (filled == filled.min(axis=1, keepdims=True)).astype(float)
    wins /= wins.sum(axis=1, keepdims=True)
    ww = w[counts] / w[counts].sum()
    return ww @ wins


def order_probability(values, weights, order: Sequence[int]) -> float:
    """P(the candidates rank in ``order``, lowest first): the weight of members whose
    values (members, candidates) are strictly increasing along ``order``; a member with a
    NaN in it does not count as agreeing (left out only if all its values are NaN)."""
    v = np.asarray(values, dtype=float)
    w = np.asarray(weights, dtype=float)
    counts = np.isfinite(v).any(axis=1) & (w > 0)
    if not counts.any():
        return float("nan")
    ranked = v[counts][:, list(order)]
    agree = np.all(np.diff(ranked, axis=1) > 0, axis=1)
    ww = w[counts] / w[counts].sum()
    return float(ww[agree].sum())


def effective_size(weights) -> float:
    """Kish's effective number of members, (sum w)^2 / sum w^2."""
    w = np.asarray(weights, dtype=float)
    return float(w.sum() ** 2 / (w**2).sum()) if (w > 0).any() else 0.0


def weighted_share(flags, weights) -> float:
    """The share of weight whose ``flags`` are true (members with a NaN flag left out)."""
    f = np.asarray(flags, dtype=float)
    w = np.asarray(weights, dtype=float)
    keep = np.isfinite(f) & (w > 0)
    if not keep.any():
        return float("nan")
    return float((w[keep] * (f[keep] > 0)).sum() / w[keep].sum())


__all__ = [
    "HIGH",
    "LOW",
    "MEDIAN",
    "Band",
    "band",
    "effective_size",
    "finite_or_none",
    "lowest_probability",
    "order_probability",
    "quantile_of",
    "weighted_quantile",
    "weighted_share",
]
