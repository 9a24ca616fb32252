"""Extended sliding mode observer (ESMO), eq. (10) with Remark 3's smoothed switching.

Estimates x^ = [x1, x2, x3, xe] (angle, velocity, pressure term Da·PL/Ja and the lumped
matched disturbance) from the measured angle ``y`` and the pump command ``u``:

    v     = eta * s((y - x^1)/eps)     s = tanh, or sign with ``switching="sign"``
    x^1'  = x^2 + v
    x^2'  = x^3 + f1(x^2) + 3 w v
    x^3'  = f2(y, x^2, x^3) + g2(y) u + x^e + 3 w² v
    x^e'  = w³ v

Between samples ``y`` and ``u`` are held and the observer is integrated with ``substeps``
forward-Euler steps; one step per millisecond is not enough, because f1's friction slope
near zero speed (about -3840 1/s with Table 1) would make a single Euler step unstable.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehakit._jit import njit
from ehakit.model import f1, f2, g2
from ehakit.params.spec import ParameterError, spec, validate

SWITCHING = ("tanh", "sign")
N_OBS = 4
# Packed observer vector layout.
OMEGA, ETA, EPS, SIGN, SUBSTEPS = range(5)


@dataclass(frozen=True)
class ESMO:
    """ESMO settings. eta and eps are not in the paper; defaults give L = eta/eps = 250 1/s.

    Inside the tanh boundary layer the observer is linear with fast gain L = eta/eps and
    error polynomial s⁴ + L (s + w)³, Hurwitz only for L > 9w/8 (135 1/s at w = 120).
    L = 250 (about 2w) keeps a factor 1.85 of margin over that bound. Larger L is not
    better here: on the Table 1 rig the tracking error and the chattering of u both grow
    roughly in proportion to L (docs/design-notes.md has the scan). eta = 2 rad/s exceeds
    the largest velocity error seen; eps = 8 mrad spans about 25 encoder counts, so
    quantisation does not make the injection chatter.
    """

    omega: float = spec(120.0, 0, 1e5, "rad/s", "observer bandwidth (paper: 120)", lo_open=True)
    eta: float = spec(
        2.0, 0, 1e6, "rad/s", "switching gain (above the largest |x~2|)", lo_open=True
    )
    eps: float = spec(8e-3, 0, 10.0, "rad", "tanh boundary-layer width", lo_open=True)
    substeps: float = spec(10, 1, 1000, "-", "Euler steps per sample", integer=True)
    switching: str = "tanh"

    def __post_init__(self) -> None:
        validate(self, "observer.")
        if self.switching not in SWITCHING:
            raise ParameterError(
                f"observer.switching = {self.switching!r}; allowed: {', '.join(SWITCHING)}"
            )

    def pack(self) -> np.ndarray:
        """Packed float64 vector read by the kernels."""
        return np.array(
            [self.omega, self.eta, self.eps, float(self.switching == "sign"), self.substeps],
            dtype=np.float64,
        )

    def initial_estimate(self, y0: float) -> np.ndarray:
        """x^(0) = [y0, 0, 0, 0]: only the angle is known at start [rad, rad/s, rad/s², rad/s³]."""
        return np.array([y0, 0.0, 0.0, 0.0], dtype=np.float64)


@njit
def injection(o, xh, y):
    """Switching term v = eta s((y - x^1)/eps) [rad/s]."""
    e = y - xh[0]
    if o[SIGN] > 0.5:
        if e > 0.0:
            return o[ETA]
        if e < 0.0:
            return -o[ETA]
        return 0.0
    return o[ETA] * math.tanh(e / o[EPS])


@njit
def propagate(o, m, xh, y, u, ts):
    """Advance the estimate ``xh`` in place over one sample of ``ts`` seconds, y and u held."""
    w = o[OMEGA]
    steps = int(o[SUBSTEPS])
    h = ts / steps
    gain = g2(m, y)
    for _ in range(steps):
        v = injection(o, xh, y)
        d1 = xh[1] + v
        d2 = xh[2] + f1(m, xh[1]) + 3.0 * w * v
        d3 = f2(m, y, xh[1], xh[2]) + gain * u + xh[3] + 3.0 * w * w * v
        de = w * w * w * v
        xh[0] += h * d1
        xh[1] += h * d2
        xh[2] += h * d3
        xh[3] += h * de
