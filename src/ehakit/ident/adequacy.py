"""Does the model explain the log? The model-adequacy check of ``identify``.

A fit whose model is right leaves the sensors' noise: residuals at the noise level the
data show by themselves (their second differences, the encoder's quantum), and white. An
effect the model lacks leaves a residual above that level, smooth over many samples, and
usually tied to some signal (the angle's rate for an unmodelled lag or delay, its
acceleration for inertia, the sign of the rate for friction). The statistics, per
measured channel:

* ``level``: the residual's RMS over the sensor noise the data show (1 if only noise is
  left; at most about 1 for a quantised angle, whose error stays within ±q/2);
* ``smooth``: the RMS of its 10-sample running mean over what white noise of that level
  gives (1 for white residuals, up to √10 ≈ 3.2 for residuals smooth over 10 samples):
  a variance-ratio test, ``smooth²`` has standard error √(4·10/(3N)) about 1 for white
  residuals. Only for a channel whose noise is well above its floor (an encoder's
  quantisation error is a staircase, smooth however right the model is; a noisy reading
  dithers it);
* **structural alternatives**: the fit is repeated with each of the effects the model
  most often misses between command and pump (a motor lag, an actuation delay) freed, if
  not already fitted; one that lowers χ² by more than ``LR_CHI2`` (a likelihood-ratio
  test) is an effect the log shows and the model lacks;
* with a hold-out log, the hold-out's residual RMS over the fit's (the identified rig
  predicts new data as well as it fits its own).

The check fires when ``level > LEVEL``, or ``smooth² > SMOOTH`` and ``SMOOTH_Z`` standard
errors above 1, on a channel; or an alternative passes its test; or the hold-out ratio
exceeds ``HOLDOUT``. Then the intervals are not reliable (noise-only ones assume only
noise is left; robust ones miss what pulls every segment the same way) and ``identify``
says so. The thresholds were set on logs of the truth rig (noise and quantisation, and
quantisation only: the virtual rig's encoder), measured in docs/identification.md,
"Model adequacy".
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ehakit.ident.fit import FitState, Problem, noise_floors
from ehakit.ident.uncertainty import autocorrelation_time

LEVEL = 1.5
SMOOTH = 1.1  # variance ratio (smooth²) that counts as an effect ...
SMOOTH_Z = 5.0  # ... when this many standard errors above 1
HOLDOUT = 1.5
LR_CHI2 = 25.0  # a freed structural parameter lowering χ² by more explains something ...
SEGMENTS_BETTER = 0.6  # ... if it does in more than this share of the segments
WINDOW = 10  # samples of the running mean
DITHER = 1.5  # a channel's noise over its floor above which its residual should be white
CHANNELS = ("angle", "p1", "p2")
WARNING = "the model does not explain this log; the intervals are not reliable"


@dataclass
class Adequacy:
    """The check's statistics and verdict (see the module notes)."""

    adequate: bool
    channels: dict[str, dict] = field(default_factory=dict)
    holdout_ratio: float | None = None
    alternatives: list[dict] = field(default_factory=list)
    correlation_ms: float = 0.0
    signature: list[tuple[str, float]] = field(default_factory=list)
    findings: list[str] = field(default_factory=list)

    def message(self) -> str:
        """One paragraph: the verdict and what the residuals look like."""
        head = "the model explains the log (residuals at the sensors' noise, white)"
        if not self.adequate:
            head = WARNING
        return head + ("; " + "; ".join(self.findings) if self.findings else "")

    def to_json(self) -> dict:
        return {
            "adequate": self.adequate,
            "channels": self.channels,
            "holdout_ratio": self.holdout_ratio,
            "alternatives": self.alternatives,
            "correlation_ms": self.correlation_ms,
            "signature": {name: rho for name, rho in self.signature},
            "message": self.message(),
        }


def _running_mean_ratio(r: np.ndarray, seg_id: np.ndarray, use: np.ndarray) -> float:
    """RMS of the WINDOW-sample running mean of ``r`` (windows inside one segment, on used
    samples) over the white-noise expectation RMS(r)/√WINDOW."""
    c = np.concatenate([[0.0], np.cumsum(r)])
    n = len(r) - WINDOW + 1
    if n <= 0:
        return 1.0
    means = (c[WINDOW:] - c[:-WINDOW]) / WINDOW
    same = seg_id[:n] == seg_id[WINDOW - 1 :]
    cu = np.concatenate([[0], np.cumsum(use)])
    full = (cu[WINDOW:] - cu[:-WINDOW]) == WINDOW
    ok = same & full
    if ok.sum() < 10:
        return 1.0
    level = math.sqrt(float(np.mean(r[use] ** 2)))
    if level == 0.0:
        return 1.0
    return math.sqrt(float(np.mean(means[ok] ** 2))) / (level / math.sqrt(WINDOW))


def signals(prob: Problem, st: FitState) -> dict[str, np.ndarray]:
    """Signals an unmodelled effect tends to follow, per row, none of them built from the
    row's own measurement (its noise would correlate with the residual by construction):
    the replayed angle's rate and acceleration, the sign of the rate, the command's change
    one sample before (this sample's command already reacts to this sample's noise), the
    replayed load pressure."""
    theta = st.out[:, 0]
    ts = prob.sample_time
    rate = np.gradient(theta, ts)
    acc = np.gradient(rate, ts)
    # No differences across segments (each starts from its own state).
    edges = np.concatenate([prob.starts - 1, prob.starts, prob.starts + 1])
    edges = edges[(edges >= 0) & (edges < len(theta))]
    rate[edges] = 0.0
    acc[edges] = 0.0
    u = prob.u
    du = np.zeros_like(u)
    du[2:] = u[1:-1] - u[:-2]
    return {
        "angle rate": rate,
        "angle acceleration": acc,
        "sign of the rate": np.sign(rate),
        "command change": du,
        "load pressure": st.out[:, 1] - st.out[:, 2],
    }


def check(
    prob: Problem,
    st: FitState,
    noise: np.ndarray,
    holdout: tuple[Problem, FitState] | None = None,
    alternatives: list[dict] | None = None,
) -> Adequacy:
    """The adequacy of the fit ``st`` of ``prob``; ``noise`` (3,) is the sensors' noise
    level per channel from the data (:func:`ehakit.ident.fit.initial_sigma`);
    ``alternatives`` the structural alternatives tried (``{"name", "value", "unit",
    "chi2_drop"}``)."""
    seg_id = np.repeat(np.arange(prob.n_segments), prob.lengths)
    raw = (st.out - prob.meas) * prob.mask
    floors = noise_floors(prob)
    stats, findings, fired = {}, [], False
    for c, name in enumerate(CHANNELS):
        use = prob.mask[:, c] > 0
        if not use.any():
            continue
        r = raw[:, c] / noise[c]
        level = math.sqrt(float(np.mean(r[use] ** 2)))
        # A quantisation error is a staircase, smooth however right the model: judge the
        # smoothness only where the sensor's noise dithers it (noise above the floor).
        dithered = noise[c] > DITHER * floors[c]
        smooth = _running_mean_ratio(r, seg_id, use) if dithered else None
        stats[name] = {
            "level": level,
            "smooth": smooth,
            "samples": len(r),
            "noise": float(noise[c]),
        }
        vr_se = math.sqrt(4.0 * WINDOW / (3.0 * int(use.sum())))
        smooth_fires = smooth is not None and (
            smooth**2 > SMOOTH and (smooth**2 - 1.0) / vr_se > SMOOTH_Z
        )
        if level > LEVEL or smooth_fires:
            fired = True
            unit = f"{math.degrees(noise[c]):.3g} deg" if c == 0 else f"{noise[c] / 1e3:.3g} kPa"
            smooth_text = (
                f", smooth (its {WINDOW}-sample mean {smooth:.2g}x what white noise gives)"
                if smooth is not None else ""
            )  # fmt: skip
            findings.append(
                f"{name} residual RMS {level:.2g}x the sensor noise ({unit}){smooth_text}"
            )
    tau = autocorrelation_time(raw[:, 0], prob.starts)
    corr_ms = tau * prob.sample_time * 1e3
    sig = []
    r0 = raw[:, 0]
    for label, x in signals(prob, st).items():
        a, b = x - x.mean(), r0 - r0.mean()
        den = math.sqrt(float(np.dot(a, a) * np.dot(b, b)))
        if den > 0:
            sig.append((label, float(np.dot(a, b) / den)))
    sig.sort(key=lambda item: -abs(item[1]))
    tried = list(alternatives or [])
    for alt in tried:
        if explains(alt):
            fired = True
            findings.append(
                f"freeing {alt['name']} (to {alt['value']:.3g} {alt['unit']}) lowers χ² by "
                f"{alt['chi2_drop']:.3g}: the log shows an effect the fitted model lacks "
                f"(add {alt['name']} to --params)"
            )
    ratio = None
    if holdout is not None:
        hp, hs = holdout
        fit_rms = math.sqrt(float(np.mean(raw[:, 0] ** 2)))
        hold_rms = math.sqrt(float(np.mean(((hs.out - hp.meas) * hp.mask)[:, 0] ** 2)))
        ratio = hold_rms / fit_rms if fit_rms > 0 else None
        if ratio is not None and ratio > HOLDOUT:
            fired = True
            findings.append(
                f"the identified rig predicts the hold-out log {ratio:.2g}x worse (angle RMS) "
                "than it fits the identification log"
            )
    if fired:
        findings.append(f"the angle residual is correlated over {corr_ms:.3g} ms")
        if sig and abs(sig[0][1]) >= 0.3:
            findings.append(
                f"it follows the {sig[0][0]} (correlation {sig[0][1]:+.2f}): look for an "
                f"effect the model lacks that acts with it{_hint(sig[0][0])}"
            )
    return Adequacy(not fired, stats, ratio, tried, corr_ms, sig[:3], findings)


def explains(alt: dict) -> bool:
    """Does a freed structural effect explain part of the log: χ² lower by more than
    :data:`LR_CHI2` and most segments fitting better (the segment states settling into
    other basins moves χ² by as much in a few segments, not in most)?"""
    return alt["chi2_drop"] > LR_CHI2 and alt["segments_better"] > SEGMENTS_BETTER


def _hint(signal: str) -> str:
    return {
        "angle rate": " (a lag or delay between command and pump, viscous friction)",
        "angle acceleration": " (inertia, a lag)",
        "sign of the rate": " (Coulomb friction, backlash)",
        "command change": " (a delay of the command, motor dynamics)",
        "load pressure": " (leakage, compliance)",
    }.get(signal, "")
