"""Super-twisting controller (STW), Sec. 4.1:

    e = y - x1d,   u = -l1 |e|^(1/2) sign(e) + v,   v' = -l2 sign(e)

The integral state ``v`` is clamped to the output limit (anti-windup).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from ehakit._jit import njit
from ehakit.control.base import ESCALE, GAINS, ULIM, USCALE, Controller, check_gain_units
from ehakit.params.spec import spec

L1, L2 = GAINS, GAINS + 1
V = 0


@dataclass(frozen=True)
class STW(Controller):
    """The paper's super-twisting baseline: l1 = 4.58e2, l2 = 15."""

    kind: ClassVar[int] = 2
    name: ClassVar[str] = "stw"

    l1: float = spec(4.58e2, 0, 1e9, "u/e^0.5", "proportional-root gain")
    l2: float = spec(15.0, 0, 1e9, "u/s", "twisting (integral) gain")
    gain_units: str = "rad-rad/s"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_gain_units(self.gain_units)

    def _scales(self) -> tuple[float, float]:
        return check_gain_units(self.gain_units)

    def _gains(self) -> list[float]:
        return [self.l1, self.l2]


@njit
def stw_output(c, cs, y, r, ts):
    """Pump command [rad/s]; integrates ``v`` in ``cs``."""
    e = (y - r) * c[ESCALE]
    s = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
    u = (-c[L1] * math.sqrt(abs(e)) * s + cs[V]) * c[USCALE]
    vmax = c[ULIM] / c[USCALE]
    cs[V] = min(max(cs[V] - c[L2] * s * ts, -vmax), vmax)
    lim = c[ULIM]
    return min(max(u, -lim), lim)
