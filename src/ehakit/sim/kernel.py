"""The compiled sampled-data loop: sensor -> controller (+ESMO) -> hold -> plant (RK4).

At each sample k (t = k·Ts) the encoder reads the angle, the controller computes ``u_k``,
the command passes the computation delay and the driver, and the plant is integrated over
[t_k, t_k + Ts] with ``substeps`` fixed RK4 steps while the command is held.
Row k of the log is the state at t_k with the command computed there.
"""

from __future__ import annotations

import math

import numpy as np
from numba import types

from ehakit._jit import njit, row_view
from ehakit.control.interface import CORRECT_TYPE, PREDICT_TYPE, STEP_TYPE, VECTOR
from ehakit.control.sample import control_sample
from ehakit.model import DA as M_DA
from ehakit.model import JA as M_JA
from ehakit.model import f1, f2, g2
from ehakit.plant import (
    N_PACKED,
    N_STATE,
    OMEGA,
    P1,
    P2,
    PUMP,
    PVAP,
    TAUM,
    THETA,
    drive,
    floor_pressure,
    health,
    hold,
    rhs,
    rhs_call,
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

# Batch kernel: runs advance in groups of LANES, interleaved parameter-major in one flat
# buffer (row r of lane j at r * LANES + j) so the plant loop over lanes vectorises.
# Rows: the five plant states, the held driver command, the RK4 step [s], the last RK4
# stage's slopes, the running RK4 sum, then the packed plant vector.
LANES = 8
U_ROW = N_STATE
H_ROW = U_ROW + 1
K_ROW = H_ROW + 1
ACC_ROW = K_ROW + N_STATE
P_ROW = ACC_ROW + N_STATE
N_ROWS = P_ROW + N_PACKED


@njit
def measure(theta, noise, counts):
    """Encoder reading [rad]: angle plus noise, quantised to whole counts (if counts > 0)."""
    y = theta + noise
    if counts > 0.0:
        q = 2.0 * math.pi / counts
        y = math.floor(y / q + 0.5) * q
    return y


@njit(inline="always")
def sample_front(
    step, correct, predict, k, ts, p, c, m, o, sensor, r, rd, rdd, noise_k, cs, xh, truth,
    pending, x, log, row, full,
):  # fmt: skip
    """Controller side of sample ``k``: encoder, controller + observer, delay line, driver, log.

    ``r, rd, rdd`` is the reference at t_k (:func:`ehakit.reference.reference_at`). ``x``
    holds the plant state at t_k (copied into the scratch ``truth`` the controller sees);
    for an ideal motor its pump speed is set to the driver output. Writes log row ``row``
    (if >= 0) and returns ``(u, u_drive)`` [rad/s].
    """
    t = k * ts
    y = measure(x[THETA], noise_k, sensor[COUNTS])
    if full and row >= 0:
        # The estimate at t_k, the one u_k and v_k are computed from; control_sample
        # then advances it to t_k+1. Observers with fewer slots log NaN.
        n_est = xh.shape[0]
        for i in range(4):
            log[row, 11 + i] = xh[i] if i < n_est else np.nan
    for i in range(N_STATE):
        truth[i] = x[i]
    u, v = control_sample(step, correct, predict, c, m, o, cs, xh, truth, y, r, rd, rdd, ts)
    u_drive = sample_back(k, t, p, m, sensor, pending, x, log, row, full, r, rd, y, u, v)
    return u, u_drive


@njit(inline="always")
def apply_command(k, p, sensor, pending, x, u):
    """The command's way to the pump at sample ``k``: the computation delay line
    (``pending``, ``sensor[DELAY]`` samples), the driver (deadband, speed limit) and, for
    an ideal motor, the pump speed in ``x`` set to the driver output. Returns the driver
    output [rad/s]."""
    delay = int(sensor[DELAY])
    if delay > 0:
        slot = k % delay
        u_applied = pending[slot]
        pending[slot] = u
    else:
        u_applied = u
    return drive(x, u_applied, p)


@njit(inline="always")
def sample_back(k, t, p, m, sensor, pending, x, log, row, full, r, rd, y, u, v):
    """Plant side of sample ``k`` once the command ``u`` [rad/s] is known: delay line,
    driver, log row ``row`` (if >= 0). Returns the driver output [rad/s]."""
    u_drive = apply_command(k, p, sensor, pending, x, u)
    if row >= 0:
        th, om, pa, pb, n = x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP]
        if full:
            _, dom, dpa, dpb, _ = rhs_call(th, om, pa, pb, n, u_drive, p, 0, 1, p[TAUM] > 0.0)
            x3 = m[M_DA] * (pa - pb) / m[M_JA]
            dx3 = m[M_DA] * (dpa - dpb) / m[M_JA]
            qv3, qv4, qv5, qv6 = valve_flows(x, p)
            log[row, 0] = t
            log[row, 1] = r
            log[row, 2] = rd
            log[row, 3] = th
            log[row, 4] = om
            log[row, 5] = pa
            log[row, 6] = pb
            log[row, 7] = n
            log[row, 8] = y
            log[row, 9] = u
            log[row, 10] = u_drive
            log[row, 15] = v
            log[row, 16] = x3
            log[row, 17] = dom - x3 - f1(m, om)
            log[row, 18] = dx3 - f2(m, th, om, x3) - g2(m, th) * u
            log[row, 19] = qv3
            log[row, 20] = qv4
            log[row, 21] = qv5
            log[row, 22] = qv6
        else:
            log[row, 0] = th - r
            log[row, 1] = u
            log[row, 2] = u_drive
    return u_drive


@njit(inline="always")
def estimate_finite(u, xh):
    """Are the command and every estimate slot finite."""
    total = u
    for i in range(xh.shape[0]):
        total += xh[i]
    return math.isfinite(total)


@njit(inline="always")
def sample_status(x, p, u, xh):
    """Health code after a sample: the plant's, or 4 if the controller output broke."""
    status = health(x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP], p)
    if status == 0 and not estimate_finite(u, xh):
        status = 4
    return status


I64 = types.int64
MATRIX = types.float64[:, ::1]
FUNCS = (STEP_TYPE, CORRECT_TYPE, PREDICT_TYPE)
CLOSED_LOOP_SIGNATURE = types.UniTuple(I64, 2)(
    *FUNCS, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, I64,
    types.float64, I64, VECTOR, I64, types.boolean, MATRIX, VECTOR,
)  # fmt: skip


@njit(signature=CLOSED_LOOP_SIGNATURE)
def closed_loop(
    step, correct, predict, p, c, m, o, sensor, ref, x0, cs0, xh0, n_steps, ts, substeps,
    noise, log_start, full, log, fail_state,
):  # fmt: skip
    """Run the loop for ``n_steps`` samples; fill ``log`` from sample ``log_start`` on.

    ``step``, ``correct``, ``predict`` are the controller's and observer's compiled parts
    (first-class functions, :mod:`ehakit.control.interface`); ``cs0``/``xh0`` the memory
    and estimate from ``Controller.init``. ``full`` selects :data:`FULL_COLUMNS` (else
    :data:`METRIC_COLUMNS`). Returns ``(status, k)``: status 0 on success, else a
    :data:`ehakit.plant.HEALTH_MESSAGES` code with ``k`` the sample at whose end the state
    broke (copied into ``fail_state``).
    """
    x = x0.copy()
    cs = cs0.copy()
    xh = xh0.copy()
    truth = np.empty(N_STATE)
    pending = np.zeros(max(int(sensor[DELAY]), 1))
    h = ts / substeps
    for k in range(n_steps):
        r_k, rd_k, rdd_k = reference_at(ref, k * ts)
        u, u_drive = sample_front(
            step, correct, predict, k, ts, p, c, m, o, sensor, r_k, rd_k, rdd_k, noise[k], cs,
            xh, truth, pending, x, log, k - log_start, full,
        )  # fmt: skip
        hold(x, u_drive, p, h, substeps)
        status = sample_status(x, p, u, xh)
        if status != 0:
            fail_state[:] = x
            return status, k + 1
    return 0, n_steps


@njit
def rk4_lanes(buf, lag):
    """One RK4 step on all LANES runs of the interleaved buffer, in place; lane j steps
    ``buf[H_ROW * LANES + j]`` seconds with its held command ``buf[U_ROW * LANES + j]``.

    Stage by stage, the exact arithmetic of :func:`ehakit.plant.rk4_at`, so every lane ends
    bit-identical to a single-run step. The loop over lanes holds one inlined
    right-hand side and vectorises. ``lag``: does any lane have a motor lag. The closed
    loop steps every lane by Ts/substeps; the open-loop replay of logs
    (:mod:`ehakit.ident.replay`) gives each lane its own step (a command that takes effect
    part-way through a sample).
    """
    L = LANES
    for stage in range(4):
        first = stage == 0
        last = stage == 3
        wt = 1.0 if last else 2.0
        for j in range(L):
            h = buf[H_ROW * L + j]
            cf = h if last else 0.5 * h
            w = h / 6.0
            x0 = buf[j]
            x1 = buf[L + j]
            x2 = buf[2 * L + j]
            x3 = buf[3 * L + j]
            x4 = buf[4 * L + j]
            s0 = x0 if first else x0 + cf * buf[K_ROW * L + j]
            s1 = x1 if first else x1 + cf * buf[(K_ROW + 1) * L + j]
            s2 = x2 if first else x2 + cf * buf[(K_ROW + 2) * L + j]
            s3 = x3 if first else x3 + cf * buf[(K_ROW + 3) * L + j]
            s4 = x4 if first else x4 + cf * buf[(K_ROW + 4) * L + j]
            d0, d1, d2, d3, d4 = rhs(
                s0, s1, s2, s3, s4, buf[U_ROW * L + j], buf, P_ROW * L + j, L, lag
            )
            a0 = d0 if first else buf[ACC_ROW * L + j] + wt * d0
            a1 = d1 if first else buf[(ACC_ROW + 1) * L + j] + wt * d1
            a2 = d2 if first else buf[(ACC_ROW + 2) * L + j] + wt * d2
            a3 = d3 if first else buf[(ACC_ROW + 3) * L + j] + wt * d3
            a4 = d4 if first else buf[(ACC_ROW + 4) * L + j] + wt * d4
            buf[K_ROW * L + j] = d0
            buf[(K_ROW + 1) * L + j] = d1
            buf[(K_ROW + 2) * L + j] = d2
            buf[(K_ROW + 3) * L + j] = d3
            buf[(K_ROW + 4) * L + j] = d4
            buf[ACC_ROW * L + j] = a0
            buf[(ACC_ROW + 1) * L + j] = a1
            buf[(ACC_ROW + 2) * L + j] = a2
            buf[(ACC_ROW + 3) * L + j] = a3
            buf[(ACC_ROW + 4) * L + j] = a4
            buf[j] = x0 + w * a0 if last else x0
            buf[L + j] = x1 + w * a1 if last else x1
            pv = buf[(P_ROW + PVAP) * L + j]
            buf[2 * L + j] = floor_pressure(x2 + w * a2, pv) if last else x2
            buf[3 * L + j] = floor_pressure(x3 + w * a3, pv) if last else x3
            buf[4 * L + j] = x4 + w * a4 if last else x4


I64_VECTOR = types.int64[::1]
LANES_SIGNATURE = types.void(
    *FUNCS, I64, I64, MATRIX, MATRIX, MATRIX, MATRIX, MATRIX, MATRIX, MATRIX, MATRIX, MATRIX,
    I64, types.float64, I64, MATRIX, I64_VECTOR, types.boolean, types.float64[:, :, ::1],
    MATRIX, I64_VECTOR, I64_VECTOR,
)  # fmt: skip


@njit(nogil=True, signature=LANES_SIGNATURE)
def closed_loop_lanes(
    step, correct, predict, first, count, p, c, m, o, sensor, ref, x0, cs0, xh0, n_steps, ts,
    substeps, noise, log_start, full, logs, fail_state, status, k_end,
):  # fmt: skip
    """:func:`closed_loop` for runs ``first .. first+count-1`` (count <= LANES) at once.

    All runs share one controller step and observer (``step``, ``correct``, ``predict``);
    ``cs0``/``xh0`` hold each run's initial memory and estimate.

    Inputs are stacked one run per row (``p[i]`` is run i's packed plant, ``noise[i]`` its
    noise, ``logs[i]`` its log); the runs share ``n_steps``, ``ts`` and ``substeps``. The
    controller side runs lane by lane; the plant's RK4 runs on all lanes in one loop over
    an interleaved buffer, which vectorises. Per-lane rows are taken with
    :func:`ehakit._jit.row_view` (no reference counting in the sample loop). Every lane
    does exactly the arithmetic of :func:`closed_loop`, so each run's log equals its
    single-run log bit for bit.
    Writes ``status[i]``, ``k_end[i]`` (and ``fail_state[i]``) as closed_loop returns them.
    """
    L = LANES
    buf = np.empty(N_ROWS * L)
    x = np.empty((L, N_STATE))
    cs = np.zeros((L, cs0.shape[1]))
    xh = np.zeros((L, xh0.shape[1]))
    truth = np.empty(N_STATE)
    width = 1
    for j in range(count):
        width = max(width, int(sensor[first + j, DELAY]))
    pending = np.zeros((L, width))
    alive = np.zeros(L, dtype=np.bool_)
    for j in range(L):
        i = first + min(j, count - 1)  # idle lanes repeat the last run, results unused
        x[j] = x0[i]
        cs[j] = cs0[i]
        xh[j] = xh0[i]
        for r in range(N_PACKED):
            buf[(P_ROW + r) * L + j] = p[i, r]
        buf[U_ROW * L + j] = 0.0
        buf[H_ROW * L + j] = ts / substeps
        alive[j] = j < count
    lag = False
    for j in range(count):
        lag = lag or p[first + j, TAUM] > 0.0
    n_alive = count
    u = np.zeros(L)
    # Runs of a Monte Carlo batch usually share their reference: then it is computed once
    # a sample for all lanes (the same call on the same numbers, so the same bits).
    shared = True
    for j in range(1, count):
        for q in range(ref.shape[1]):
            shared = shared and ref[first + j, q] == ref[first, q]
    for k in range(n_steps):
        t = k * ts
        # Lane 0's reference (every lane's if shared).
        r_k, rd_k, rdd_k = reference_at(row_view(ref, first), t)
        for j in range(count):
            if alive[j]:
                i = first + j
                if j > 0 and not shared:
                    r_k, rd_k, rdd_k = reference_at(row_view(ref, i), t)
                u[j], buf[U_ROW * L + j] = sample_front(
                    step, correct, predict, k, ts, row_view(p, i), row_view(c, i),
                    row_view(m, i), row_view(o, i), row_view(sensor, i), r_k, rd_k, rdd_k,
                    noise[i, k], row_view(cs, j), row_view(xh, j), truth, row_view(pending, j),
                    row_view(x, j), row_view(logs, i), k - log_start[i], full,
                )  # fmt: skip
        for j in range(L):
            for r in range(N_STATE):
                buf[r * L + j] = x[j, r]
        for _ in range(substeps):
            rk4_lanes(buf, lag)
        for j in range(count):
            if alive[j]:
                i = first + j
                for r in range(N_STATE):
                    x[j, r] = buf[r * L + j]
                code = sample_status(row_view(x, j), row_view(p, i), u[j], row_view(xh, j))
                if code != 0:
                    status[i] = code
                    k_end[i] = k + 1
                    fail_state[i] = x[j]
                    alive[j] = False
                    n_alive -= 1
                    # Park the lane on its start state so it computes harmless numbers.
                    x[j] = x0[i]
                    buf[U_ROW * L + j] = 0.0
        if n_alive == 0:
            return
    for j in range(count):
        if alive[j]:
            status[first + j] = 0
            k_end[first + j] = n_steps
