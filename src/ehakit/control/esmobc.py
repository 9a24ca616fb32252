"""ESMO-based backstepping controller with dynamic surface filters (ESMOBC), eqs. (22)-(26).

    e1 = x1 - x1d,  e2 = x^2 - a1f,  e3 = x^3 - a2f,   Ti a'if + aif = ai
    a1 = -k1 e1 + x1d' - v
    a2 = -k2 e2 - e1 - f1(x^2) + a'1f - 3 w v
    u  = (-k3 e3 - e2 - f2(y, x^2, x^3) - x^e - 3 w² v + a'2f) / g2(y)

The printed eq. (25) omits +a'2f although eq. (26) needs it; ``printed_law=True`` drops it
so the difference can be shown.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ehakit.control.base import ULIM, Controller
from ehakit.model import f1, f2, g2
from ehakit.params.spec import spec

# settings: [u_limit, k1, k2, k3, T1, T2, printed_law, observer omega]
K1, K2, K3, T1, T2, PRINTED, OMEGA = range(1, 8)
# memory: DSC filter states and the started flag
A1F, A2F, STARTED = 0, 1, 2


def esmobc_step(c, m, cs, xh, truth, y, r, rd, rdd, ts, v):
    """Pump command [rad/s] from the estimate ``xh`` and injection ``v``; updates filters."""
    w = c[OMEGA]
    e1 = y - r
    a1 = -c[K1] * e1 + rd - v
    if cs[STARTED] < 0.5:
        cs[A1F] = a1
    da1f = (a1 - cs[A1F]) / c[T1]
    e2 = xh[1] - cs[A1F]
    a2 = -c[K2] * e2 - e1 - f1(m, xh[1]) + da1f - 3.0 * w * v
    if cs[STARTED] < 0.5:
        cs[A2F] = a2
        cs[STARTED] = 1.0
    da2f = (a2 - cs[A2F]) / c[T2]
    e3 = xh[2] - cs[A2F]
    numerator = -c[K3] * e3 - e2 - f2(m, y, xh[1], xh[2]) - xh[3] - 3.0 * w * w * v
    if c[PRINTED] < 0.5:
        numerator += da2f
    u = numerator / g2(m, y)
    cs[A1F] += ts * da1f
    cs[A2F] += ts * da2f
    lim = c[ULIM]
    return min(max(u, -lim), lim)


@dataclass(frozen=True)
class ESMOBC(Controller):
    """The paper's controller with its published gains (Sec. 4.1)."""

    name: ClassVar[str] = "esmobc"
    memory_size: ClassVar[int] = 3
    uses_observer: ClassVar[str | None] = "esmo"
    linear_states: ClassVar[tuple] = ((A1F, "a1f", 1e-2), (A2F, "a2f", 1.0))
    flag_slots: ClassVar[tuple] = (STARTED,)
    step = staticmethod(esmobc_step)

    k1: float = spec(80.0, 0, 1e6, "1/s", "angle error gain", lo_open=True)
    k2: float = spec(505.0, 0, 1e6, "1/s", "velocity error gain", lo_open=True)
    k3: float = spec(30.0, 0, 1e6, "1/s", "pressure-term error gain", lo_open=True)
    T1: float = spec(0.01, 0, 10, "s", "first DSC filter time constant", lo_open=True)
    T2: float = spec(0.01, 0, 10, "s", "second DSC filter time constant", lo_open=True)
    printed_law: bool = False

    def values(self) -> list[float]:
        """k1, k2, k3, T1, T2, printed_law, then the observer's omega (the law needs w)."""
        return [self.k1, self.k2, self.k3, self.T1, self.T2, float(self.printed_law),
                self.observer.omega]  # type: ignore[union-attr]  # fmt: skip

    def steady_memory(self, rate: float, xh3: float, pump: float) -> np.ndarray:
        """Memory at steady sliding at ``rate`` [rad/s] (analysis): a1f = v0, a2f = x^3."""
        return np.array([rate, xh3, 1.0])

    @classmethod
    def search_space(cls):
        """A decade either side of the paper's gains; ESMO as (omega, L/omega, eps)."""
        from ehakit.params.search import L_RATIO, Gain, around

        paper = cls()
        dec = "a decade either side of the paper's value"
        filt = "1 ms (one sample: forward-Euler DSC filter monotone) to 0.1 s (10x the paper)"
        return (
            around("k1", paper.k1, 1, "1/s", dec),
            around("k2", paper.k2, 1, "1/s", dec),
            around("k3", paper.k3, 1, "1/s", dec),
            Gain("T1", 1e-3, 0.1, "s", filt),
            Gain("T2", 1e-3, 0.1, "s", filt),
            around("observer.omega", paper.observer.omega, 0.7, "rad/s",
                   "x5 either side of the paper's 120 rad/s"),
            Gain(L_RATIO, 1.45, 25.0, "-",
                 "L = eta/eps over omega: from 1.25 x the worst-slope stability bound "
                 "(about 1.16, reduced model 9/8) to 12x the paper's 2.08"),
            around("observer.eps", paper.observer.eps, 1, "rad", dec),
        )  # fmt: skip
