"""PID with filtered derivative and clamping anti-windup; PIDVFF adds velocity feed-forward.

    e = x1d - y,   u = Kp e + Ki ∫e + Kd D[e] + Kv x1d'

D is a first-order filtered derivative (time constant ``Tf``); the integrator holds while
the output is saturated and the error would drive it further. Gains read in
``gain_units`` (the paper does not state them, see equations.md §6).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ehakit.control.base import ULIM, Controller, check_gain_units
from ehakit.params.spec import spec

# settings: [u_limit, error scale, output scale, Kp, Ki, Kd, Kv, Tf]
ESCALE, USCALE, KP, KI, KD, KV, TF = range(1, 8)
# memory: integral (as a command), filtered derivative, last error, started flag
INTEGRAL, DFILT, EPREV, STARTED = 0, 1, 2, 3


def pid_step(c, m, cs, xh, truth, y, r, rd, rdd, ts, v):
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


@dataclass(frozen=True)
class PID(Controller):
    """The paper's PID baseline: Kp = 2.25e3, Ki = 1.25e2, Kd = 11.5."""

    name: ClassVar[str] = "pid"
    memory_size: ClassVar[int] = 4
    linear_states: ClassVar[tuple] = (
        (INTEGRAL, "integral", 10.0), (DFILT, "dfilt", 1e-2), (EPREV, "eprev", 1e-2),
    )  # fmt: skip
    flag_slots: ClassVar[tuple] = (STARTED,)
    step = staticmethod(pid_step)

    Kp: float = spec(2.25e3, 0, 1e9, "u/e", "proportional gain")
    Ki: float = spec(1.25e2, 0, 1e9, "u/(e·s)", "integral gain")
    Kd: float = spec(11.5, 0, 1e9, "u·s/e", "derivative gain")
    Kv: float = spec(0.0, 0, 1e9, "u·s/e", "velocity feed-forward gain (PIDVFF)")
    Tf: float = spec(2e-3, 0, 10, "s", "derivative filter time constant", lo_open=True)
    gain_units: str = "rad-rad/s"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_gain_units(self.gain_units)

    def values(self) -> list[float]:
        """Error and output scales of ``gain_units``, then Kp, Ki, Kd, Kv, Tf."""
        return [*check_gain_units(self.gain_units), self.Kp, self.Ki, self.Kd, self.Kv, self.Tf]

    def steady_memory(self, rate: float, xh3: float, pump: float) -> np.ndarray:
        """Memory at steady sliding (analysis): the integral carries the command ``pump``."""
        e_scale, u_scale = check_gain_units(self.gain_units)
        return np.array([pump / u_scale - self.Kv * rate * e_scale, 0.0, 0.0, 1.0])

    @classmethod
    def search_space(cls):
        """Two decades below, three above the paper's gains (their units are not stated)."""
        from ehakit.params.search import Gain, around

        paper = cls()
        wide = "two decades below, three above the paper's value (gain units not stated)"
        gains = (
            around("Kp", paper.Kp, 2, "u/e", wide, up=3),
            around("Ki", paper.Ki, 2, "u/(e·s)", wide, up=3),
            around("Kd", paper.Kd, 2, "u·s/e", wide, up=3),
            Gain("Tf", 2e-4, 2e-2, "s", "0.2 to 20 samples at 1 kHz"),
        )
        if paper.Kv > 0:
            gains = (*gains, around("Kv", paper.Kv, 2, "u·s/e", wide, up=3))
        return gains


@dataclass(frozen=True)
class PIDVFF(PID):
    """PID plus velocity feed-forward, Kv = 1.15e2 (the paper's PIDVFF)."""

    name: ClassVar[str] = "pidvff"
    Kv: float = spec(1.15e2, 0, 1e9, "u·s/e", "velocity feed-forward gain")
