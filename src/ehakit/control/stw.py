"""Super-twisting controller (STW), Sec. 4.1:

    e = y - x1d,   u = -l1 |e|^(1/2) sign(e) + v,   v' = -l2 sign(e)

The integral state ``v`` is clamped to the output limit (anti-windup).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

from ehakit.control.base import ULIM, Controller, check_gain_units
from ehakit.params.spec import spec

# settings: [u_limit, error scale, output scale, l1, l2]; memory: the twisting integral
ESCALE, USCALE, L1, L2 = range(1, 5)
V = 0


def stw_step(c, m, cs, xh, truth, y, r, rd, rdd, ts, v):
    """Pump command [rad/s]; integrates ``v`` in ``cs``."""
    e = (y - r) * c[ESCALE]
    s = 1.0 if e > 0.0 else (-1.0 if e < 0.0 else 0.0)
    u = (-c[L1] * math.sqrt(abs(e)) * s + cs[V]) * c[USCALE]
    vmax = c[ULIM] / c[USCALE]
    cs[V] = min(max(cs[V] - c[L2] * s * ts, -vmax), vmax)
    lim = c[ULIM]
    return min(max(u, -lim), lim)


@dataclass(frozen=True)
class STW(Controller):
    """The paper's super-twisting baseline: l1 = 4.58e2, l2 = 15."""

    name: ClassVar[str] = "stw"
    memory_size: ClassVar[int] = 1
    linearizable: ClassVar[bool] = False
    not_linearizable: ClassVar[str] = "it is not differentiable at zero error (|e|^1/2 sign e)"
    linear_states: ClassVar[tuple] = ((V, "v_stw", 10.0),)
    step = staticmethod(stw_step)

    l1: float = spec(4.58e2, 0, 1e9, "u/e^0.5", "proportional-root gain")
    l2: float = spec(15.0, 0, 1e9, "u/s", "twisting (integral) gain")
    gain_units: str = "rad-rad/s"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_gain_units(self.gain_units)

    def values(self) -> list[float]:
        """Error and output scales of ``gain_units``, then l1, l2."""
        return [*check_gain_units(self.gain_units), self.l1, self.l2]

    @classmethod
    def search_space(cls):
        """Two decades below, three above the paper's gains (their units are not stated)."""
        from ehakit.params.search import around

        paper = cls()
        wide = "two decades below, three above the paper's value (gain units not stated)"
        return (
            around("l1", paper.l1, 2, "u/e^0.5", wide, up=3),
            around("l2", paper.l2, 2, "u/s", wide, up=3),
        )
