"""PID with filtered derivative and clamping anti-windup; PIDVFF adds velocity feed-forward.

    e = x1d - y,   u = Kp e + Ki ∫e + Kd D[e] + Kv x1d'

D is a first-order filtered derivative (time constant ``Tf``); the integrator holds while
the output is saturated and the error would drive it further. Gains read in
``gain_units`` (the paper does not state them, see equations.md §6).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ehakit._jit import njit
from ehakit.control.base import ESCALE, GAINS, ULIM, USCALE, Controller, check_gain_units
from ehakit.params.spec import spec

KP, KI, KD, KV, TF = (GAINS + i for i in range(5))
INTEGRAL, DFILT, EPREV, STARTED = 0, 1, 2, 3


@dataclass(frozen=True)
class PID(Controller):
    """The paper's PID baseline: Kp = 2.25e3, Ki = 1.25e2, Kd = 11.5."""

    kind: ClassVar[int] = 1
    name: ClassVar[str] = "pid"

    Kp: float = spec(2.25e3, 0, 1e9, "u/e", "proportional gain")
    Ki: float = spec(1.25e2, 0, 1e9, "u/(e·s)", "integral gain")
    Kd: float = spec(11.5, 0, 1e9, "u·s/e", "derivative gain")
    Kv: float = spec(0.0, 0, 1e9, "u·s/e", "velocity feed-forward gain (PIDVFF)")
    Tf: float = spec(2e-3, 0, 10, "s", "derivative filter time constant", lo_open=True)
    gain_units: str = "rad-rad/s"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_gain_units(self.gain_units)

    def _scales(self) -> tuple[float, float]:
        return check_gain_units(self.gain_units)

    def _gains(self) -> list[float]:
        return [self.Kp, self.Ki, self.Kd, self.Kv, self.Tf]


@dataclass(frozen=True)
class PIDVFF(PID):
    """PID plus velocity feed-forward, Kv = 1.15e2 (the paper's PIDVFF)."""

    name: ClassVar[str] = "pidvff"
    Kv: float = spec(1.15e2, 0, 1e9, "u·s/e", "velocity feed-forward gain")


@njit
def pid_output(c, cs, y, r, rd, ts):
    """Pump command [rad/s]; updates integral and derivative-filter memory in ``cs``."""
    es = c[ESCALE]
    e = (r - y) * es
    if cs[STARTED] < 0.5:
        cs[EPREV] = e
        cs[STARTED] = 1.0
    raw = (e - cs[EPREV]) / ts
    cs[DFILT] += ts / (c[TF] + ts) * (raw - cs[DFILT])
    cs[EPREV] = e
    out = c[KP] * e + cs[INTEGRAL] + c[KD] * cs[DFILT] + c[KV] * rd * es
    u = out * c[USCALE]
    lim = c[ULIM]
    saturated = (u > lim and e > 0.0) or (u < -lim and e < 0.0)
    if not saturated:
        cs[INTEGRAL] += c[KI] * e * ts
    return min(max(u, -lim), lim)
