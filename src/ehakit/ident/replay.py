"""Open-loop replay of a logged command through the compiled truth plant, in batch lanes.

The logged command ``u_k`` is the plant's input whatever controller produced it, so the
plant can be re-simulated from it alone: at each sample the driver turns ``u_k`` into
``u_drive`` (deadband, saturation), an ideal motor takes that speed at once, and the plant
is integrated over the sample with it held, exactly as the simulator's loop does
(:mod:`ehakit.sim.kernel`). Row k of the replay is the state at t_k, as in a simulated log.

**Actuation delay within a sample.** On a real-time loop the command of tick k reaches
the rig some time ``d_k`` after the tick's deadline (``send_ms`` in ``ehakit run``'s log:
reading, computing and writing take time), so over [t_k, t_k + d_k] the rig still runs
on ``u_{k-1}``. The replay then integrates that part with ``n1 = ceil(d_k/h)`` RK4 steps
of ``d_k/n1`` and the rest with ``substeps + 1 - n1`` steps of ``(Ts - d_k)/(...)``, each
at most the rig's step h = Ts/substeps; with no delay it is the simulator's
``substeps`` steps of h, bit for bit.

**Lanes.** For multiple shooting the log is cut into segments, each replayed from its own
initial state, and a finite-difference Jacobian replays every segment once per
perturbed parameter or state (a *job*: one packed plant, one set of start states, one
mean delay). Every (job, segment) pair is an independent trajectory; :func:`replay_lanes`
advances them LANES at a time with the batch engine's lane step
(:func:`ehakit.sim.kernel.rk4_lanes`, the same SIMD loop ``simulate_batch`` runs), and
:class:`Replayer` spreads the lane groups over threads (the kernel releases the GIL).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ehakit._jit import njit, row_view
from ehakit.plant import N_PACKED, N_STATE, PUMP, TAUM, driver_output, health
from ehakit.sim.kernel import H_ROW, LANES, N_ROWS, P_ROW, U_ROW, rk4_lanes

# Output columns of a replay: angle [rad], chamber pressures [Pa abs].
OUT_THETA, OUT_P1, OUT_P2 = 0, 1, 2
N_OUT = 3
# Lane groups per thread task (a few per thread balance a shared machine).
TASKS_PER_WORKER = 4


@njit(nogil=True)
def replay_lanes(
    P, u, u_prev, delay, d_job, split, traj_job, traj_seg, starts, lengths, rows, X0, ts,
    substeps, t_first, t_last, out, status, x_end,
):  # fmt: skip
    """Replay trajectories ``t_first .. t_last-1``, LANES at a time.

    Parameters
    ----------
    P : (J, N_PACKED) packed plant of each job (:func:`ehakit.plant.pack_plant`).
    u, u_prev : (N,) command applied at each sample [rad/s] (after any computation delay)
        and the one before it (what the rig runs on until the sample's command arrives).
    delay : (N,) per-sample actuation delay about the job's mean [s].
    d_job : (J,) each job's mean actuation delay [s]; the delay of sample k is
        ``delay[k] + d_job[job]`` clipped to [0, Ts).
    split : False promises that every delay is 0 (the simulator's substeps, no split).
    traj_job, traj_seg : (T,) job and segment of each trajectory.
    starts, lengths : (S,) first sample and sample count of each segment.
    rows : (S,) the row of ``out`` that holds each segment's first sample.
    X0 : (T, 5) initial state [theta, omega, P1, P2, n] of each trajectory.
    ts, substeps : sample time [s] and RK4 steps per sample.
    out : (J, R, 3) written with angle, P1, P2 at each replayed sample of the job.
    status : (T,) written with 0 or the health code at which the trajectory broke (its
        remaining rows then repeat the last good sample).
    x_end : (T, 5) written with each trajectory's state one sample after its last row.
    """
    L = LANES
    h = ts / substeps
    buf = np.empty(N_ROWS * L)
    broken = np.zeros(L, dtype=np.bool_)
    frozen = np.zeros((L, N_OUT))
    ud_prev = np.zeros(L)
    ud = np.zeros(L)
    h1 = np.zeros(L)
    h2 = np.zeros(L)
    n1s = np.zeros(L, dtype=np.int64)
    ideal = np.zeros(L, dtype=np.bool_)
    for g0 in range(t_first, t_last, L):
        count = min(L, t_last - g0)
        longest = 0
        lag = False
        for j in range(L):
            t = g0 + min(j, count - 1)  # idle lanes repeat the last trajectory, unused
            job = traj_job[t]
            for r in range(N_PACKED):
                buf[(P_ROW + r) * L + j] = P[job, r]
            for r in range(N_STATE):
                buf[r * L + j] = X0[t, r]
            buf[U_ROW * L + j] = 0.0
            buf[H_ROW * L + j] = h
            broken[j] = False
            ideal[j] = P[job, TAUM] <= 0.0
            lag = lag or not ideal[j]
            longest = max(longest, lengths[traj_seg[t]])
        for k in range(longest):
            for j in range(L):
                t = g0 + min(j, count - 1)
                seg = traj_seg[t]
                i = starts[seg] + min(k, lengths[seg] - 1)
                job = traj_job[t]
                if j < count and k < lengths[seg]:
                    row = rows[seg] + k
                    if broken[j]:
                        for c in range(N_OUT):
                            out[job, row, c] = frozen[j, c]
                    else:
                        out[job, row, OUT_THETA] = buf[j]
                        out[job, row, OUT_P1] = buf[2 * L + j]
                        out[job, row, OUT_P2] = buf[3 * L + j]
                p = row_view(P, job)
                ud[j] = driver_output(u[i], p)
                if split:
                    d = delay[i] + d_job[job]
                    d = 0.0 if d < 0.0 else d
                    d = ts * (1.0 - 1e-12) if d >= ts else d
                    n1 = min(math.ceil(d / h), substeps)
                    n1s[j] = n1
                    ud_prev[j] = driver_output(u_prev[i], p)
                    h1[j] = d / n1 if n1 > 0 else 0.0
                    h2[j] = (ts - d) / (substeps + 1 - n1) if n1 > 0 else h
                    if ideal[j]:
                        buf[PUMP * L + j] = ud_prev[j] if n1 > 0 else ud[j]
                else:
                    buf[U_ROW * L + j] = ud[j]
                    if ideal[j]:
                        buf[PUMP * L + j] = ud[j]
            if split:
                for step in range(substeps + 1):
                    for j in range(L):
                        n1 = n1s[j]
                        if step < n1:
                            buf[U_ROW * L + j] = ud_prev[j]
                            buf[H_ROW * L + j] = h1[j]
                        else:
                            buf[U_ROW * L + j] = ud[j]
                            # No delay: a zero step first, then the simulator's substeps.
                            buf[H_ROW * L + j] = 0.0 if n1 == 0 and step == 0 else h2[j]
                            if step == n1 and n1 > 0 and ideal[j]:
                                buf[PUMP * L + j] = ud[j]
                    rk4_lanes(buf, lag)
            else:
                for _ in range(substeps):
                    rk4_lanes(buf, lag)
            for j in range(count):
                t = g0 + j
                seg = traj_seg[t]
                if k >= lengths[seg]:
                    continue
                if not broken[j]:
                    code = health(
                        buf[j], buf[L + j], buf[2 * L + j], buf[3 * L + j], buf[4 * L + j],
                        row_view(P, traj_job[t]),
                    )  # fmt: skip
                    if code != 0:
                        status[t] = code
                        broken[j] = True
                        for c in range(N_OUT):
                            frozen[j, c] = out[traj_job[t], rows[seg] + k, c]
                        # Park the lane on its start state so it computes harmless numbers.
                        for r in range(N_STATE):
                            buf[r * L + j] = X0[t, r]
                if k == lengths[seg] - 1:
                    if broken[j]:
                        x_end[t, 0] = frozen[j, OUT_THETA]
                        x_end[t, 1] = 0.0
                        x_end[t, 2] = frozen[j, OUT_P1]
                        x_end[t, 3] = frozen[j, OUT_P2]
                        x_end[t, 4] = 0.0
                    else:
                        for r in range(N_STATE):
                            x_end[t, r] = buf[r * L + j]


def delayed(u: np.ndarray, delay_samples: int) -> np.ndarray:
    """The command the driver received: ``u`` shifted by the computation delay (0 before)."""
    if delay_samples <= 0:
        return np.ascontiguousarray(u, dtype=float)
    out = np.zeros_like(u, dtype=float)
    out[delay_samples:] = u[:-delay_samples]
    return out


@dataclass
class Replay:
    """What one call of :meth:`Replayer.run` returns.

    ``out`` (J, N, 3): each job's angle and pressures at every sample of the segments run;
    ``ok`` (J, S): the segment's trajectory did not break (segments not run: True);
    ``x_end`` (J, S, 5): each trajectory's state after its last sample.
    """

    out: np.ndarray
    ok: np.ndarray
    x_end: np.ndarray


@dataclass
class Replayer:
    """The logs' commands and segments, replayed for many jobs at once on threads.

    ``u``, ``u_prev`` [rad/s] and ``delay`` [s] are per sample (all logs stacked);
    ``starts``/``lengths`` the segments; ``ts``/``substeps`` the replay's timing;
    ``workers`` threads (None: all cores).
    """

    u: np.ndarray
    u_prev: np.ndarray
    delay: np.ndarray
    starts: np.ndarray
    lengths: np.ndarray
    ts: float
    substeps: int
    workers: int | None = None
    jitter: np.ndarray = field(init=False, repr=False)  # (S,) a segment has a nonzero delay

    def __post_init__(self):
        self.u = np.ascontiguousarray(self.u, dtype=float)
        self.u_prev = np.ascontiguousarray(self.u_prev, dtype=float)
        self.delay = np.ascontiguousarray(self.delay, dtype=float)
        self.starts = np.ascontiguousarray(self.starts, dtype=np.int64)
        self.lengths = np.ascontiguousarray(self.lengths, dtype=np.int64)
        self.workers = max(1, int(self.workers or os.cpu_count() or 1))
        nonzero = np.concatenate([[0], np.cumsum(self.delay != 0.0)])
        self.jitter = nonzero[self.starts + self.lengths] > nonzero[self.starts]

    @property
    def n_segments(self) -> int:
        return len(self.starts)

    def run(
        self,
        pvecs: np.ndarray,
        x0: np.ndarray,
        d_job: np.ndarray | None = None,
        segments: np.ndarray | None = None,
    ) -> Replay:
        """Replay ``segments`` (default: all, in order) for every job.

        ``pvecs`` (J, N_PACKED) packed plants; ``x0`` (J, s, 5) start states of the
        segments run (or (s, 5), shared by every job); ``d_job`` (J,) mean actuation
        delays [s] (default 0). The output's rows are the samples of the segments run, in
        the order given.
        """
        pvecs = np.ascontiguousarray(np.atleast_2d(pvecs), dtype=float)
        n_jobs = pvecs.shape[0]
        segs = (
            np.arange(self.n_segments) if segments is None
            else np.asarray(segments, dtype=np.int64)
        )  # fmt: skip
        n_seg = len(segs)
        x0 = np.asarray(x0, dtype=float)
        if x0.ndim == 2:
            x0 = np.broadcast_to(x0, (n_jobs, *x0.shape))
        d_job = np.zeros(n_jobs) if d_job is None else np.ascontiguousarray(d_job, dtype=float)
        lengths = self.lengths[segs]
        starts = self.starts[segs]
        rows = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        # Trajectories sorted by length (longest first), so a lane group shares its length.
        order = np.argsort(-lengths, kind="stable")
        traj_seg = np.tile(order, n_jobs)
        traj_job = np.repeat(np.arange(n_jobs, dtype=np.int64), n_seg)
        X0 = np.ascontiguousarray(x0[traj_job, traj_seg])
        n_traj = len(traj_seg)
        out = np.zeros((n_jobs, int(lengths.sum()), N_OUT))
        status = np.zeros(n_traj, dtype=np.int64)
        x_end = np.zeros((n_traj, N_STATE))
        split = bool(np.any(d_job != 0.0) or np.any(self.jitter[segs]))
        args = (
            pvecs, self.u, self.u_prev, self.delay, d_job, split, traj_job, traj_seg,
            starts, lengths, rows, X0, self.ts, self.substeps,
        )  # fmt: skip
        groups = -(-n_traj // LANES)
        per = max(1, -(-groups // (self.workers * TASKS_PER_WORKER))) * LANES
        bounds = [(a, min(a + per, n_traj)) for a in range(0, n_traj, per)]
        if self.workers == 1 or len(bounds) == 1:
            for a, b in bounds:
                replay_lanes(*args, a, b, out, status, x_end)
        else:
            pool = _pool(self.workers)
            futures = [
                pool.submit(replay_lanes, *args, a, b, out, status, x_end) for a, b in bounds
            ]
            for f in futures:
                f.result()
        ok = np.ones((n_jobs, n_seg), dtype=bool)
        ok[traj_job, traj_seg] = status == 0
        ends = np.zeros((n_jobs, n_seg, N_STATE))
        ends[traj_job, traj_seg] = x_end
        return Replay(out, ok, ends)


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(workers: int) -> ThreadPoolExecutor:
    """One thread pool per worker count, kept for the process (replays are many and short)."""
    if workers not in _POOLS:
        _POOLS[workers] = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="replay")
    return _POOLS[workers]
