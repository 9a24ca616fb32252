"""Open-loop replay of a logged command through the compiled truth plant.

The logged command ``u_k`` is the plant's input whatever controller produced it, so the
plant can be re-simulated from it alone: at each sample the driver turns ``u_k`` into
``u_drive`` (deadband, saturation), an ideal motor takes that speed at once, and
:func:`ehakit.plant.hold` integrates the plant over the sample with it held, exactly as
the simulator's loop does (:mod:`ehakit.sim.kernel`). Row k of the replay is the state at
t_k, as in a simulated log.

For multiple shooting the log is cut into segments, each replayed from its own initial
state; :func:`replay_segments` runs them all in one compiled call that releases the GIL,
so the columns of a finite-difference Jacobian run on several threads at once.
"""

from __future__ import annotations

import numpy as np

from ehakit._jit import njit
from ehakit.plant import P1, P2, THETA, drive, health, hold

# Output columns of a replay: angle [rad], chamber pressures [Pa abs].
OUT_THETA, OUT_P1, OUT_P2 = 0, 1, 2
N_OUT = 3


@njit(nogil=True)
def replay_segments(p, u, starts, lengths, x0, ts, substeps, out, status, x_end):
    """Replay segment s from state ``x0[s]`` over samples ``starts[s] .. +lengths[s]-1``.

    Parameters
    ----------
    p : packed plant (:func:`ehakit.plant.pack_plant`).
    u : command applied at each sample [rad/s] (after any computation delay).
    starts, lengths : int arrays, one entry per segment.
    x0 : (S, 5) initial states [theta, omega, P1, P2, n].
    ts, substeps : sample time [s] and RK4 steps per sample.
    out : (N, 3) written with angle, P1, P2 at each replayed sample.
    status : (S,) int, written with 0 or the health code at which the segment broke
        (its remaining rows then repeat the last good state).
    x_end : (S, 5) written with each segment's state one sample after its last row (the
        start of the next segment, if the plant ran on), for a continuity start.
    """
    h = ts / substeps
    x = np.empty(5)
    for s in range(len(starts)):
        x[:] = x0[s]
        status[s] = 0
        broke = False
        for k in range(starts[s], starts[s] + lengths[s]):
            if not broke:
                u_drive = drive(x, u[k], p)
            out[k, OUT_THETA] = x[THETA]
            out[k, OUT_P1] = x[P1]
            out[k, OUT_P2] = x[P2]
            if broke:
                continue
            hold(x, u_drive, p, h, substeps)
            code = health(x[0], x[1], x[2], x[3], x[4], p)
            if code != 0:
                status[s] = code
                broke = True
                x[:] = np.array([out[k, 0], 0.0, out[k, 1], out[k, 2], 0.0])
        x_end[s] = x


def delayed(u: np.ndarray, delay_samples: int) -> np.ndarray:
    """The command the driver received: ``u`` shifted by the computation delay (0 before)."""
    if delay_samples <= 0:
        return np.ascontiguousarray(u, dtype=float)
    out = np.zeros_like(u, dtype=float)
    out[delay_samples:] = u[:-delay_samples]
    return out
