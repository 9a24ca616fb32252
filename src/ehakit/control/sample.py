"""One controller sample, compiled: observer injection, control law, observer update.

This is the only per-sample code path. The simulation engine, the batch engine and
:meth:`Controller.update` (for a real rig) all call :func:`control_sample`.
"""

from __future__ import annotations

from ehakit._jit import njit
from ehakit.control.base import KIND
from ehakit.control.esmobc import esmobc_output
from ehakit.control.pid import pid_output
from ehakit.control.stw import stw_output
from ehakit.observers.esmo import injection, propagate


@njit
def control_sample(c, m, o, cs, xh, y, r, rd, rdd, ts):
    """Return ``(u, v)``: pump command [rad/s] and ESMO injection [rad/s].

    ``cs`` (controller memory) and ``xh`` (ESMO estimate) are advanced in place.
    """
    v = injection(o, xh, y)
    kind = int(c[KIND])
    if kind == 0:
        u = esmobc_output(c, m, o, cs, xh, v, y, r, rd, ts)
    elif kind == 1:
        u = pid_output(c, cs, y, r, rd, ts)
    else:
        u = stw_output(c, cs, y, r, ts)
    propagate(o, m, xh, y, u, ts)
    return u, v
