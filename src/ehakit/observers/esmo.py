"""Extended sliding mode observer (ESMO), eq. (10) with Remark 3's smoothed switching.

Estimates x^ = [x1, x2, x3, xe] (angle, velocity, pressure term Da·PL/Ja and the lumped
matched disturbance) from the measured angle ``y`` and the pump command ``u``:

    v     = eta * s((y - x^1)/eps)     s = tanh, or sign with ``switching="sign"``
    x^1'  = x^2 + v
    x^2'  = x^3 + f1(x^2) + 3 w v
    x^3'  = f2(y, x^2, x^3) + g2(y) u + x^e + 3 w² v
    x^e'  = w³ v

Between samples ``y`` and ``u`` are held and the observer takes ``substeps`` forward-Euler
steps of Ts/substeps. The default is one update per sample, as a digital controller on the
rig computes it. Linearised at standstill, f1's friction slope is -(Ba + Af (tau1 - tau2))/Ja
= -3840 1/s with Table 1 (measured by central differences of ``f1``: -3840.0 at 0 rad/s,
-1520 at 0.01, -125 at 0.02), so the x^2 pole of one 1-ms Euler step is 1 - 3.84 = -2.84 and
a linear analysis (``ehakit analyze``, the check of ``ehakit tune``) calls it unstable. The
slope only holds for |x^2| below about 1/tau1 = 0.01 rad/s, where tanh saturates, so the
update does not diverge: it leaves a bounded oscillation of x^2 at standstill (measured on
``air-friction-rig``: rms x^2 - x2 while |x2| < 0.01 rad/s is 0.015-0.020 rad/s with one step,
0.007-0.010 with ten). With one step ESMOBC runs all three scenarios on ``table1``,
``table1-low-leak`` and ``air-friction-rig``. The step count changes the answer (fast-light
Me 0.11 deg with one step, 0.46 with ten, on ``air-friction-rig``); docs/model.md has the table.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ehakit._jit import njit
from ehakit.model import f1, f2, g2
from ehakit.observers.base import Observer
from ehakit.params.spec import ParameterError, spec

SWITCHING = ("tanh", "sign")
N_OBS = 4
# Packed observer vector layout.
OMEGA, ETA, EPS, SIGN, SUBSTEPS = range(5)


@dataclass(frozen=True)
class ESMO(Observer):
    """ESMO settings. eta and eps are not in the paper; defaults give L = eta/eps = 250 1/s.

    Inside the tanh boundary layer the observer is linear with fast gain L = eta/eps and
    error polynomial s⁴ + L (s + w)³, Hurwitz only for L > 9w/8 (135 1/s at w = 120).
    L = 250 (about 2w) keeps a factor 1.85 of margin over that bound. Larger L buys little
    and costs chattering (``python examples/esmo_gain_scan.py``, one step per sample): on
    ``table1`` Me stays within 0.064-0.114 deg for L = 140-1000 while TV(u) grows 2.8-4.9x
    from L = 250 to 1000; on ``table1-low-leak`` Me falls with L (fast-light 0.92 deg at 250,
    0.64 at 1000) and TV(u) grows 9-16 %. eta = 2 rad/s exceeds
    the largest velocity error seen; eps = 8 mrad spans about 25 encoder counts, so
    quantisation does not make the injection chatter.
    """

    omega: float = spec(120.0, 0, 1e5, "rad/s", "observer bandwidth (paper: 120)", lo_open=True)
    eta: float = spec(
        2.0, 0, 1e6, "rad/s", "switching gain (above the largest |x~2|)", lo_open=True
    )
    eps: float = spec(8e-3, 0, 10.0, "rad", "tanh boundary-layer width", lo_open=True)
    substeps: float = spec(1, 1, 1000, "-", "Euler steps per sample", integer=True)
    switching: str = "tanh"

    name: ClassVar[str] = "esmo"
    estimate_size: ClassVar[int] = N_OBS
    estimate_names: ClassVar[tuple[str, ...]] = ("xh1", "xh2", "xh3", "xhe")

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.switching not in SWITCHING:
            raise ParameterError(
                f"observer.switching = {self.switching!r}; allowed: {', '.join(SWITCHING)}"
            )

    def values(self) -> list[float]:
        """Packed layout: omega, eta, eps, sign flag, substeps (see OMEGA ... SUBSTEPS)."""
        return [self.omega, self.eta, self.eps, float(self.switching == "sign"), self.substeps]

    def initial_estimate(self, y0: float) -> np.ndarray:
        """x^(0) = [y0, 0, 0, 0]: only the angle is known at start [rad, rad/s, rad/s², rad/s³]."""
        return np.array([y0, 0.0, 0.0, 0.0], dtype=np.float64)

    # ----- its stability limits (the pre-run checks and the analysis read them) ----------
    @property
    def fast_gain(self) -> float:
        """L = eta/eps [1/s]: the observer's linear gain inside the tanh boundary layer."""
        return self.eta / self.eps

    def euler_stable(self, sample_time: float, substeps: int | None = None) -> bool:
        """Is the forward-Euler update of ``substeps`` (default: its own) steps per sample of
        ``sample_time`` [s] stable for the reduced error system (|1 + h λ| < 1, h = Ts/m,
        for every eigenvalue λ of :func:`error_matrix`; the model's slopes set to zero)."""
        m = int(self.substeps if substeps is None else substeps)
        lam = np.linalg.eigvals(error_matrix(self.omega, self.fast_gain))
        return bool(np.all(np.abs(1.0 + (sample_time / m) * lam) < 1.0))

    def stable_substeps(self, sample_time: float, most: int = 1000) -> int:
        """The fewest Euler steps per sample that keep the update stable (0: none <= most)."""
        return next((m for m in range(1, most + 1) if self.euler_stable(sample_time, m)), 0)

    def pre_run_warnings(self, sample_time: float) -> list[str]:
        """Settings outside the observer's stable range, as warning sentences: inside the
        boundary layer the error polynomial s⁴ + L(s + ω)³ is Hurwitz only for L > 9ω/8,
        and the forward-Euler update must be stable at the sample time (measured: PID at
        Ts = 3.5 ms with one step ran until its ESMO monitor overflowed, at 6.2 s)."""
        L, w = self.fast_gain, self.omega
        if 9 * w / 8 >= L:
            return [
                f"observer eta/eps = {L:.4g} 1/s is at or below 9*omega/8 = {9 * w / 8:.4g} "
                "1/s: inside the boundary layer the ESMO's error polynomial s^4 + L(s+omega)^3 "
                "is not Hurwitz (raise eta or lower eps)"
            ]
        if self.euler_stable(sample_time):
            return []
        need = self.stable_substeps(sample_time)
        fix = f">= {need}" if need else "(none up to 1000 is stable: lower the sample time)"
        return [
            f"the ESMO's forward-Euler step h = Ts/observer.substeps = "
            f"{sample_time / self.substeps:.3g} s is unstable for eta/eps = {L:.4g} 1/s, "
            f"omega = {w:g} rad/s: set controller.observer.substeps {fix}"
        ]


def error_matrix(omega: float, L: float, a1: float = 0.0, b2: float = 0.0, b3: float = 0.0):
    """The ESMO's error system inside the boundary layer, x~' = M x~ (bandwidth ``omega``
    [rad/s], fast gain ``L`` [1/s]; the design model's slopes a1 = f1'(x^2) [1/s],
    b2 = df2/dx2 [1/s²], b3 = df2/dx3 [1/s], zero for the reduced model). The analysis
    (:mod:`ehakit.analysis.boundary_layer`) derives it and builds on it."""
    w = omega
    return np.array(
        [
            [-L, 1.0, 0.0, 0.0],
            [-3.0 * w * L, a1, 1.0, 0.0],
            [-3.0 * w * w * L, b2, b3, 1.0],
            [-(w**3) * L, 0.0, 0.0, 0.0],
        ]
    )


@njit(inline="always")
def _inject(o, e):
    """v = eta s(e/eps) [rad/s] for the angle error ``e`` = y - x^1 [rad], branch-free."""
    sign = o[ETA] * ((1.0 if e > 0.0 else 0.0) - (1.0 if e < 0.0 else 0.0))
    smooth = o[ETA] * math.tanh(e / o[EPS])
    return sign if o[SIGN] > 0.5 else smooth


@njit
def injection(o, xh, y):
    """Switching term v = eta s((y - x^1)/eps) [rad/s]."""
    return _inject(o, y - xh[0])


def esmo_correct(o, m, xh, y):
    """The observer's ``correct`` part: the injection v [rad/s] (the estimate is unchanged)."""
    return injection(o, xh, y)


def esmo_predict(o, m, xh, y, u, ts):
    """The observer's ``predict`` part: :func:`propagate` over one sample."""
    propagate(o, m, xh, y, u, ts)
    return 0.0


@njit(inline="always")
def euler_step(o, m, x1, x2, x3, xe, y, gain_u, h):
    """One forward-Euler step of eq. (10) with ``gain_u`` = g2(y)·u; returns the new x^."""
    w = o[OMEGA]
    v = _inject(o, y - x1)
    d1 = x2 + v
    d2 = x3 + f1(m, x2) + 3.0 * w * v
    d3 = f2(m, y, x2, x3) + gain_u + xe + 3.0 * w * w * v
    de = w * w * w * v
    return x1 + h * d1, x2 + h * d2, x3 + h * d3, xe + h * de


@njit
def propagate(o, m, xh, y, u, ts):
    """Advance the estimate ``xh`` in place over one sample of ``ts`` seconds, y and u held."""
    steps = int(o[SUBSTEPS])
    h = ts / steps
    gain_u = g2(m, y) * u
    x1, x2, x3, xe = xh[0], xh[1], xh[2], xh[3]
    for _ in range(steps):
        x1, x2, x3, xe = euler_step(o, m, x1, x2, x3, xe, y, gain_u, h)
    xh[0], xh[1], xh[2], xh[3] = x1, x2, x3, xe


ESMO.correct = staticmethod(esmo_correct)  # type: ignore[attr-defined]
ESMO.predict = staticmethod(esmo_predict)  # type: ignore[attr-defined]
