"""The closed loop for a plain-Python controller: the kernel's sample, controller in Python.

Each sample calls the same compiled pieces as :func:`ehakit.sim.kernel.closed_loop`
(``measure``, ``sample_back`` for the delay line, driver and log, ``hold`` for the plant's
RK4 substeps, ``sample_status``) and the controller's Python ``update`` in between, so a
run gives the log the kernel would give for the same law. There is no observer: the
``xh*`` columns are NaN and ``v_inj`` is 0, as for a compiled controller without one.
"""

from __future__ import annotations

import math

import numpy as np

from ehakit.control.guard import ContractError, PartFailed
from ehakit.plant import THETA, hold
from ehakit.reference import reference_at
from ehakit.sim.kernel import COUNTS, DELAY, measure, sample_back, sample_status


def python_loop(ctrl, inputs, full: bool, log: np.ndarray, fail_state: np.ndarray):
    """Run ``inputs`` (from :func:`ehakit.sim.run.prepare`) with the Python controller
    ``ctrl``; fill ``log`` like :func:`closed_loop`; return ``(status, k)`` as it does.
    A controller whose ``init``/``update`` raises, or breaks the ``(u, state)`` shape,
    raises :class:`~ehakit.control.guard.PartFailed` with the time."""
    x = inputs.x0.copy()
    p, m, sensor, ref = inputs.plant, inputs.model, inputs.sensor, inputs.reference
    ts, substeps, noise = inputs.sample_time, inputs.substeps, inputs.noise
    start = 0 if full else inputs.eval_start
    pending = np.zeros(max(int(sensor[DELAY]), 1))
    empty = np.zeros(0)
    h = ts / substeps
    label = f"controller {getattr(ctrl, 'name', '?')!r}: its "
    try:
        state = ctrl.init(float(measure(x[THETA], noise[0], sensor[COUNTS])))
    except Exception as exc:
        raise PartFailed(label + "init", exc, 0.0) from None
    for k in range(inputs.n_steps):
        t = k * ts
        r, rd, rdd = reference_at(ref, t)
        y = float(measure(x[THETA], noise[k], sensor[COUNTS]))
        truth = x.copy() if ctrl.simulator_only else None
        try:
            out = ctrl.update(state, y, (float(r), float(rd), float(rdd)), ts, truth)
            if not (isinstance(out, tuple) and len(out) == 2):
                raise ContractError(f"returned {type(out).__name__}, not (u, state)")
            u, state = out
            u = float(u)
        except PartFailed as failed:
            failed.time = t
            raise
        except Exception as exc:
            raise PartFailed(label + "update", exc, t) from None
        row = k - start
        u_drive = sample_back(k, t, p, m, sensor, pending, x, log, row, full, r, rd, y, u, 0.0)
        if full and row >= 0:
            log[row, 11:15] = math.nan
        hold(x, u_drive, p, h, substeps)
        status = int(sample_status(x, p, u, empty))
        if status != 0:
            fail_state[:] = x
            return status, k + 1
    return 0, inputs.n_steps
