"""The compiled half of the environments: one plant sample per call, the engine's arithmetic.

:func:`env_sample` advances one plant by one controller period with a held command, in
the order of :func:`ehakit.sim.kernel.sample_front` and :func:`~ehakit.sim.kernel.closed_loop`:
ESMO update with the commanded ``u`` (when the observation includes its estimates), the
sensor's delay line, :func:`~ehakit.plant.driver_output`, the ideal-motor shortcut,
:func:`~ehakit.plant.hold` (``substeps`` RK4 steps) and the plant's health check; then the
encoder reads the new angle with :func:`~ehakit.sim.kernel.measure`. A policy that outputs
what a controller outputs therefore sees the samples :func:`ehakit.simulate` logs.

:func:`vector_step` runs :func:`env_sample` for many plants in one call (the vector
environment), so a step of N environments costs one Python → machine-code transition.
"""

from __future__ import annotations

import math

from ehakit._jit import njit, row_view
from ehakit.observers.esmo import propagate
from ehakit.plant import THETA, health, hold
from ehakit.reference import reference_at
from ehakit.sim.kernel import COUNTS, apply_command, measure

# Observation layout (float64): tracking error y - r, measured angle y, reference angle,
# rate and acceleration, the previous action; with ``observe_estimates`` the ESMO's
# velocity, pressure term and lumped disturbance follow.
OBS_NAMES = ("error", "angle", "ref", "ref_rate", "ref_accel", "last_action")
EST_NAMES = ("est_velocity", "est_pressure_term", "est_disturbance")
N_OBS_BASE = len(OBS_NAMES)

# Per-environment scalars kept between calls (float64 vector ``s``).
S_K, S_Y, S_A_PREV, S_E1 = range(4)
N_SCALARS = 4


@njit(inline="always")
def write_obs(obs, s, xh, ref, ts, with_est):
    """Fill ``obs`` from the stored measurement, sample index and estimate."""
    t = s[S_K] * ts
    r, rd, rdd = reference_at(ref, t)
    obs[0] = s[S_Y] - r
    obs[1] = s[S_Y]
    obs[2] = r
    obs[3] = rd
    obs[4] = rdd
    obs[5] = s[S_A_PREV]
    if with_est:
        obs[6] = xh[1]
        obs[7] = xh[2]
        obs[8] = xh[3]


@njit(inline="always")
def env_sample(
    x, p, sensor, ref, noise, pending, o, m, xh, s, a, u_scale, ts, substeps, with_est, out
):  # fmt: skip
    """Apply action ``a`` in [-1, 1] for one sample; return the plant's health code.

    ``x`` is the plant state at t_k (advanced in place to t_k+1), ``s`` the scalars
    (:data:`S_K` ...), ``noise`` the encoder noise per sample (length n_steps + 1).
    ``out`` receives ``[u, u_drive, e1_new, |a - a_prev|]`` with ``e1_new`` = theta - r at
    t_k+1 [rad]. On a broken plant the state is restored to t_k and the code returned.
    """
    k = int(s[S_K])
    u = a * u_scale
    if with_est:
        propagate(o, m, xh, s[S_Y], u, ts)
    u_drive = apply_command(k, p, sensor, pending, x, u)
    x0, x1, x2, x3, x4 = x[0], x[1], x[2], x[3], x[4]
    hold(x, u_drive, p, ts / substeps, substeps)
    out[0] = u
    out[1] = u_drive
    out[3] = abs(a - s[S_A_PREV])
    code = health(x[0], x[1], x[2], x[3], x[4], p)
    if code == 0 and with_est and not math.isfinite(xh[1] + xh[2] + xh[3]):
        code = 4
    if code != 0:
        x[0], x[1], x[2], x[3], x[4] = x0, x1, x2, x3, x4
        out[2] = s[S_E1]
        return code
    k1 = k + 1
    r, _, _ = reference_at(ref, k1 * ts)
    s[S_K] = k1
    s[S_Y] = measure(x[THETA], noise[k1], sensor[COUNTS])
    s[S_A_PREV] = a
    s[S_E1] = x[THETA] - r
    out[2] = s[S_E1]
    return 0


@njit
def single_step(x, p, sensor, ref, noise, pending, o, m, xh, s, a, u_scale, ts, substeps, obs, out):
    """One environment step: :func:`env_sample`, then the next observation into ``obs``."""
    with_est = obs.shape[0] > N_OBS_BASE
    code = env_sample(
        x, p, sensor, ref, noise, pending, o, m, xh, s, a, u_scale, ts, substeps, with_est, out
    )
    write_obs(obs, s, xh, ref, ts, with_est)
    return code


@njit
def single_obs(s, xh, ref, ts, obs):
    """The observation of the stored sample (used after a reset)."""
    write_obs(obs, s, xh, ref, ts, obs.shape[0] > N_OBS_BASE)


@njit(nogil=True)
def vector_step(
    active, x, p, sensor, ref, noise, pending, o, m, xh, s, a, u_scale, ts, substeps, obs, out,
    codes,
):  # fmt: skip
    """:func:`single_step` for every environment ``i`` with ``active[i]``, in one call.

    Arrays are stacked one environment per row; ``codes[i]`` receives the health code.
    """
    with_est = obs.shape[1] > N_OBS_BASE
    for i in range(x.shape[0]):
        if not active[i]:
            continue
        # Rows as views without reference counts (ehakit._jit.row_view): the step is short.
        si, xhi, refi = row_view(s, i), row_view(xh, i), row_view(ref, i)
        codes[i] = env_sample(
            row_view(x, i), row_view(p, i), row_view(sensor, i), refi, row_view(noise, i),
            row_view(pending, i), o, m, xhi, si, a[i], u_scale[i], ts, substeps, with_est,
            row_view(out, i),
        )  # fmt: skip
        write_obs(row_view(obs, i), si, xhi, refi, ts, with_est)
