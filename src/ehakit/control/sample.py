"""One controller sample, compiled: observer correction, control law, observer prediction.

This is the only per-sample code path. The simulation engine, the batch engine, the
analysis map and :meth:`Controller.update` (for a real rig) all call
:func:`control_sample`, with the controller's step and the observer's parts as
first-class function values (:mod:`ehakit.control.interface`).
"""

from __future__ import annotations

import functools

import numpy as np
from numba import types

from ehakit._jit import njit
from ehakit.control.interface import (
    CORRECT_TYPE,
    PREDICT_TYPE,
    READONLY,
    STEP_TYPE,
    VECTOR,
)

#: The ``truth`` a controller sees on a real rig: NaN for every plant state.
TRUTH_ON_RIG = np.full(5, np.nan)
TRUTH_ON_RIG.setflags(write=False)


@njit(inline="always")
def control_sample(step, correct, predict, c, m, o, cs, xh, truth, y, r, rd, rdd, ts):
    """Return ``(u, v)``: pump command [rad/s] and observer correction (ESMO: injection).

    ``cs`` (controller memory) and ``xh`` (observer estimate) are advanced in place.
    """
    v = correct(o, m, xh, y)
    u = step(c, m, cs, xh, truth, y, r, rd, rdd, ts, v)
    predict(o, m, xh, y, u, ts)
    return u, v


F8 = types.float64
UPDATE_SIGNATURE = types.UniTuple(F8, 2)(
    STEP_TYPE, CORRECT_TYPE, PREDICT_TYPE, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, READONLY,
    F8, F8, F8, F8, F8,
)  # fmt: skip


@njit(signature=UPDATE_SIGNATURE)
def update_sample(step, correct, predict, c, m, o, cs, xh, truth, y, r, rd, rdd, ts):
    """:func:`control_sample` as a Python entry point (compiled once for every controller)."""
    return control_sample(step, correct, predict, c, m, o, cs, xh, truth, y, r, rd, rdd, ts)


@functools.cache
def bound_sample(step, correct, predict):
    """:func:`control_sample` compiled with these three parts bound in, for calls from
    Python one sample at a time (:meth:`Controller.update`: a rig's real-time loop).

    :func:`update_sample` takes the parts as first-class function arguments, which numba
    resolves from Python on every call: 0.3 ms or more per sample (2.5 ms at load 10 on
    the 2-core machine). Bound in, a call costs about 1 µs and computes the same bits.
    Compiled once per process and set of parts (numba does not cache closures on disk).
    """

    @njit(nogil=True)
    def sample(c, m, o, cs, xh, truth, y, r, rd, rdd, ts):
        return control_sample(step, correct, predict, c, m, o, cs, xh, truth, y, r, rd, rdd, ts)

    return sample
