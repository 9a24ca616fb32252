"""Tracking indexes of Section 4 (equations.md §7) and effort/chattering measures.

All functions reduce along the last axis, so one call serves a single run (1-D) and a
batch (2-D, one run per row). Angles come in radians and the indexes go out in degrees.
"""

from __future__ import annotations

import numpy as np

INDEXES = ("Me_deg", "mu_deg", "sigma_deg", "rmse_deg", "u_max", "u_tv", "sat_frac")
"""Names of the indexes of a run, in order: Me, mu_e, sigma_e, RMSE [deg], max abs(u)
[rad/s], total variation of u [rad/s], share of the window at the pump limit [-]."""
#: Unit of each index, in :data:`INDEXES` order.
INDEX_UNITS = {
    "Me_deg": "deg",
    "mu_deg": "deg",
    "sigma_deg": "deg",
    "rmse_deg": "deg",
    "u_max": "rad/s",
    "u_tv": "rad/s",
    "sat_frac": "-",
}


def tracking_indexes(e1: np.ndarray) -> dict[str, np.ndarray]:
    """Me = max|e1|, mu = mean|e1|, sigma = RMS of (|e1| - mu), RMSE of e1; all in degrees."""
    e = np.degrees(np.asarray(e1, dtype=float))
    a = np.abs(e)
    mu = a.mean(axis=-1)
    return {
        "Me_deg": a.max(axis=-1),
        "mu_deg": mu,
        "sigma_deg": np.sqrt(((a - mu[..., None]) ** 2).mean(axis=-1)),
        "rmse_deg": np.sqrt((e**2).mean(axis=-1)),
    }


def effort_indexes(u: np.ndarray, u_drive: np.ndarray, u_limit: float) -> dict[str, np.ndarray]:
    """max|u| [rad/s], total variation sum|Δu| [rad/s] and the share of samples at the limit.

    A sample is at the limit if the command or the driver's output reaches ``u_limit``
    (the driver's deadband keeps its output below the limit while the command is pinned).
    """
    u = np.asarray(u, dtype=float)
    bound = u_limit * (1 - 1e-9)
    at_limit = (np.abs(u) >= bound) | (np.abs(np.asarray(u_drive, dtype=float)) >= bound)
    return {
        "u_max": np.abs(u).max(axis=-1),
        "u_tv": np.abs(np.diff(u, axis=-1)).sum(axis=-1),
        "sat_frac": at_limit.mean(axis=-1),
    }


def all_indexes(
    e1: np.ndarray, u: np.ndarray, u_drive: np.ndarray, u_limit: float
) -> dict[str, np.ndarray]:
    """Every index of :data:`INDEXES` over the given (window of) samples."""
    return {**tracking_indexes(e1), **effort_indexes(u, u_drive, u_limit)}


def oscillation(
    signal: np.ndarray, dt: float, period: float, prominence: float
) -> dict[str, float]:
    """Limit-cycle measure of a 1-D ``signal`` sampled every ``dt`` [s] over a window.

    Counts the signal's peaks that stand out by at least ``prominence`` (in the signal's unit)
    from their surroundings (``scipy.signal.find_peaks``). Returns ``osc_per_period``, those
    peaks per reference ``period`` [s], ``osc_hz``, the same as a frequency [Hz], and
    ``osc_swing``, their median prominence (NaN if there are none). Smooth tracking of a sine
    gives about one such peak per period; a limit cycle gives one per cycle of its own.
    """
    from scipy.signal import find_peaks

    x = np.asarray(signal, dtype=float)
    if x.ndim != 1 or len(x) < 3 or not dt > 0 or not period > 0 or not prominence > 0:
        raise ValueError(
            "oscillation needs a 1-D signal of >= 3 samples, dt > 0, period > 0 and "
            f"prominence > 0 (got {x.shape}, dt={dt}, period={period}, prominence={prominence})"
        )
    _, props = find_peaks(x, prominence=prominence)
    span = len(x) * dt
    count = len(props["prominences"])
    swing = float(np.median(props["prominences"])) if count else float("nan")
    return {"osc_per_period": count * period / span, "osc_hz": count / span, "osc_swing": swing}
