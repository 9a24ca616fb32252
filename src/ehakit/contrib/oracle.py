"""The full-state oracle: the ESMOBC law fed the true plant state instead of the ESMO's.

It is not realisable on a rig (``simulator_only``: the real-time loop refuses it); it is
the yardstick for what output feedback costs. At each sample the step reads the truth
``[theta, omega, P1, P2, n]`` and hands ESMOBC's own compiled step
(:class:`ehakit.ESMOBC`, through its public ``step``) the estimate

    x1 = theta,  x2 = omega,  x3 = Da (P1 - P2) / Ja  (design-model Da, Ja),
    xe = lumped matched disturbance,

with injection v = 0, and the true angle as the measurement. The disturbance is the
ESMO's ``xe`` by definition, ``x3' - f2(x) - g2(x1) n``, evaluated from the truth over
the last sample: the difference quotient of x3 minus the model at the interval's midpoint,
with the pump speed that was applied (the truth's n). The truth plant's parameters are
not needed, so the oracle works on any rig and in Monte Carlo studies; the price is a
half-sample lag in xe (0 at the first sample).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from ehakit._jit import njit
from ehakit.control import ESMOBC, register_controller
from ehakit.model import DA, JA, f2, g2

# memory: ESMOBC's 3 slots, then the estimate handed to it (4), the last sample's truth
# theta, omega, x3, and a started flag.
EST = 3
PREV = 7
STARTED = 10

_esmobc_step = ESMOBC.compiled_step()


@njit(inline="always")
def _x3(m, truth):
    return m[DA] * (truth[2] - truth[3]) / m[JA]


def oracle_step(c, m, cs, xh, truth, y, r, rd, rdd, ts, v):
    """ESMOBC's step on the true state (see the module docstring)."""
    th, om, x3, n = truth[0], truth[1], _x3(m, truth), truth[4]
    xe = 0.0
    if cs[STARTED] > 0.5:
        th_m = 0.5 * (th + cs[PREV])
        om_m = 0.5 * (om + cs[PREV + 1])
        x3_m = 0.5 * (x3 + cs[PREV + 2])
        xe = (x3 - cs[PREV + 2]) / ts - f2(m, th_m, om_m, x3_m) - g2(m, th_m) * n
    cs[PREV], cs[PREV + 1], cs[PREV + 2], cs[STARTED] = th, om, x3, 1.0
    est = cs[EST : EST + 4]
    est[0], est[1], est[2], est[3] = th, om, x3, xe
    return _esmobc_step(c, m, cs, est, truth, th, r, rd, rdd, ts, 0.0)


@dataclass(frozen=True)
class Oracle(ESMOBC):
    """ESMOBC's law on the true state (simulator only): the observer's cost yardstick."""

    name: ClassVar[str] = "oracle"
    memory_size: ClassVar[int] = 11
    uses_observer: ClassVar[str | None] = None
    simulator_only: ClassVar[bool] = True
    linearizable: ClassVar[bool] = False
    not_linearizable: ClassVar[str] = "it reads the true plant state, not a measurement"
    step = staticmethod(oracle_step)


register_controller(Oracle)
