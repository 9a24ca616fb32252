"""The compiled sampled-data loop: sensor -> controller (+ESMO) -> hold -> plant (RK4).

At each sample k (t = k·Ts) the encoder reads the angle, the controller computes ``u_k``,
the command passes the computation delay and the driver, and the plant is integrated over
[t_k, t_k + Ts] with ``substeps`` fixed RK4 steps while the command is held.
Row k of the log is the state at t_k with the command computed there.
"""

from __future__ import annotations

import math

import numpy as np

from ehakit._jit import njit
from ehakit.control.base import N_CTRL_STATE
from ehakit.control.sample import control_sample
from ehakit.model import DA as M_DA
from ehakit.model import JA as M_JA
from ehakit.model import f1, f2, g2
from ehakit.plant import (
    N_STATE,
    OMEGA,
    P1,
    P2,
    PUMP,
    TAUM,
    THETA,
    driver_output,
    plant_health,
    plant_rhs,
    rk4,
    valve_flows,
)
from ehakit.reference import reference_at

FULL_COLUMNS = (
    "t",
    "ref",
    "ref_rate",
    "theta",
    "omega",
    "p1",
    "p2",
    "pump_speed",
    "y",
    "u",
    "u_drive",
    "xh1",
    "xh2",
    "xh3",
    "xhe",
    "v_inj",
    "x3",
    "d1",
    "d2",
    "qv3",
    "qv4",
    "qv5",
    "qv6",
)
METRIC_COLUMNS = ("e1", "u", "u_drive")
COL = {name: i for i, name in enumerate(FULL_COLUMNS)}

# Sensor vector: [counts_per_rev, delay_samples]
COUNTS, DELAY = 0, 1


@njit
def measure(theta, noise, counts):
    """Encoder reading [rad]: angle plus noise, quantised to whole counts (if counts > 0)."""
    y = theta + noise
    if counts > 0.0:
        q = 2.0 * math.pi / counts
        y = math.floor(y / q + 0.5) * q
    return y


@njit
def closed_loop(
    p, c, m, o, sensor, ref, x0, n_steps, ts, substeps, noise, log_start, full, log, fail_state
):
    """Run the loop for ``n_steps`` samples; fill ``log`` from sample ``log_start`` on.

    ``full`` selects :data:`FULL_COLUMNS` (else :data:`METRIC_COLUMNS`). Returns
    ``(status, k)``: status 0 on success, else a :data:`ehakit.plant.HEALTH_MESSAGES` code
    with ``k`` the sample at whose end the state broke (copied into ``fail_state``).
    """
    x = x0.copy()
    dx = np.empty(N_STATE)
    cs = np.zeros(N_CTRL_STATE)
    y0 = measure(x[THETA], noise[0], sensor[COUNTS])
    xh = np.array([y0, 0.0, 0.0, 0.0])
    delay = int(sensor[DELAY])
    pending = np.zeros(max(delay, 1))
    h = ts / substeps
    ideal_motor = p[TAUM] <= 0.0
    for k in range(n_steps):
        t = k * ts
        r, rd, rdd = reference_at(ref, t)
        y = measure(x[THETA], noise[k], sensor[COUNTS])
        row = k - log_start
        if full and row >= 0:
            # The estimate at t_k, the one u_k and v_k are computed from; control_sample
            # then advances it to t_k+1.
            log[row, 11] = xh[0]
            log[row, 12] = xh[1]
            log[row, 13] = xh[2]
            log[row, 14] = xh[3]
        u, v = control_sample(c, m, o, cs, xh, y, r, rd, rdd, ts)
        if delay > 0:
            slot = k % delay
            u_applied = pending[slot]
            pending[slot] = u
        else:
            u_applied = u
        u_drive = driver_output(u_applied, p)
        if ideal_motor:
            x[PUMP] = u_drive
        if row >= 0:
            if full:
                plant_rhs(x, u_drive, p, dx)
                x3 = m[M_DA] * (x[P1] - x[P2]) / m[M_JA]
                dx3 = m[M_DA] * (dx[P1] - dx[P2]) / m[M_JA]
                qv3, qv4, qv5, qv6 = valve_flows(x, p)
                log[row, 0] = t
                log[row, 1] = r
                log[row, 2] = rd
                log[row, 3] = x[THETA]
                log[row, 4] = x[OMEGA]
                log[row, 5] = x[P1]
                log[row, 6] = x[P2]
                log[row, 7] = x[PUMP]
                log[row, 8] = y
                log[row, 9] = u
                log[row, 10] = u_drive
                log[row, 15] = v
                log[row, 16] = x3
                log[row, 17] = dx[OMEGA] - x3 - f1(m, x[OMEGA])
                log[row, 18] = dx3 - f2(m, x[THETA], x[OMEGA], x3) - g2(m, x[THETA]) * u
                log[row, 19] = qv3
                log[row, 20] = qv4
                log[row, 21] = qv5
                log[row, 22] = qv6
            else:
                log[row, 0] = x[THETA] - r
                log[row, 1] = u
                log[row, 2] = u_drive
        th, om, pa, pb, n = x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP]
        for _ in range(substeps):
            th, om, pa, pb, n = rk4(th, om, pa, pb, n, u_drive, p, 0, 1, h)
        x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP] = th, om, pa, pb, n
        status = plant_health(x, p)
        if status == 0 and not (math.isfinite(u) and math.isfinite(xh[1] + xh[2] + xh[3])):
            status = 4
        if status != 0:
            fail_state[:] = x
            return status, k + 1
    return 0, n_steps
