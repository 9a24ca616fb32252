"""Grey-box output-error identification by multiple shooting (Levenberg-Marquardt).

The measured angle (and the chamber pressures, where logged) are compared with an
open-loop replay of the logged command (:mod:`ehakit.ident.replay`). The log is cut into
short segments (0.2 s by default), each replayed from its own initial state
``[theta, omega, P1, P2]`` (plus the pump speed if the motor has a lag); those states are
estimated with the plant parameters. Why this and not one long simulation:

* the EHA integrates: any error in pump displacement or leakage makes a long open-loop
  replay drift away from the log, so the cost of one long simulation has narrow valleys
  and local minima; over a short segment the drift stays small and the cost is close to
  quadratic in the parameters;
* friction makes the plant stick: a replay that sticks where the rig slid (or the other
  way) is wrong for the rest of the run; a segment restarts from a fitted state;
* segments are independent given their initial states, so one compiled call replays all
  of them and the Jacobian is block-sparse: the parameter columns are dense, each
  segment's state columns touch only its own rows. The normal equations are solved by
  eliminating the states segment by segment (Schur complement), so 60 segments × 4 states
  cost no more than the parameters do.

The residual is weighted per channel by its noise level (first from the data, then from
the residuals of a first fit); parameters are searched as ``ln(value)`` inside their
bounds (projected steps). The finite-difference Jacobian's columns run on threads (the
compiled replay releases the GIL).
"""

from __future__ import annotations

import dataclasses
import math
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from ehakit.ident.logs import Log, LogError
from ehakit.ident.replay import N_OUT, delayed, replay_segments
from ehakit.ident.space import IdentParam
from ehakit.params.rig import Rig
from ehakit.plant import initial_state, pack_plant

# Finite-difference steps: ln-parameters, and per state [theta, omega, P1, P2, n].
LN_STEP = 1e-5
STATE_STEP = np.array([1e-6, 1e-4, 50.0, 50.0, 1e-2])
# Smallest noise levels assumed for weighting: pressure sensor resolution [Pa].
PRESSURE_SIGMA_FLOOR = 1e3
# Each parameter needs data from several independent segments.
SEGMENTS_PER_PARAM = 2


@dataclass
class Problem:
    """The data of one identification: logs stacked, segmented, weighted."""

    rig: Rig
    params: list[IdentParam]
    logs: list[Log]
    segment_samples: int
    sample_time: float
    substeps: int
    u: np.ndarray  # applied command [rad/s], all logs stacked
    meas: np.ndarray  # (N, 3) measured angle, P1, P2 (0 where not measured)
    mask: np.ndarray  # (N, 3) 1 where measured
    starts: np.ndarray
    lengths: np.ndarray
    log_of_segment: np.ndarray
    lag: bool  # the pump speed is a state (motor lag > 0 for some parameter value)
    sigma: np.ndarray = field(default_factory=lambda: np.ones(N_OUT))
    workers: int = 1

    @property
    def n_states(self) -> int:
        """Fitted initial states per segment."""
        return 5 if self.lag else 4

    @property
    def n_segments(self) -> int:
        return len(self.starts)

    def plant_vector(self, ln_values: np.ndarray, fixed: dict[str, float] | None = None):
        """Packed plant for parameters ``exp(ln_values)`` (and fixed overrides)."""
        values = {p.name: float(math.exp(v)) for p, v in zip(self.params, ln_values, strict=True)}
        values.update(fixed or {})
        return pack_plant(dataclasses.replace(self.rig.plant, **values))

    def replay(
        self, pvec: np.ndarray, x0: np.ndarray, x_end: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Replay all segments: (N, 3) outputs and each segment's health (True: healthy).

        ``x_end`` (S, 5), if given, receives each segment's state after its last sample.
        """
        out = np.empty((len(self.u), N_OUT))
        status = np.zeros(self.n_segments, dtype=np.int64)
        if x_end is None:
            x_end = np.empty((self.n_segments, 5))
        replay_segments(
            pvec, self.u, self.starts, self.lengths, x0, self.sample_time, self.substeps,
            out, status, x_end,
        )  # fmt: skip
        return out, status == 0

    def residual(self, out: np.ndarray) -> np.ndarray:
        """Weighted residual (N, 3): (simulated - measured)/sigma where measured, else 0."""
        return (out - self.meas) * self.mask / self.sigma


def build_problem(
    logs: list[Log],
    rig: Rig,
    params: list[IdentParam],
    segment_s: float = 1.0,
    workers: int | None = None,
) -> Problem:
    """Stack and segment the logs; check they share one sample time and are long enough."""
    ts = logs[0].sample_time
    for log in logs[1:]:
        if abs(log.sample_time - ts) > 1e-6 * ts:
            raise LogError(
                f"{log.source}: sample time {log.sample_time:.6g} s differs from "
                f"{logs[0].source}'s {ts:.6g} s; identify logs of one sample time together"
            )
    h = rig.timing.sample_time / rig.timing.substeps
    substeps = max(1, round(ts / h))
    seg = max(10, round(segment_s / ts))
    starts, lengths, owner = [], [], []
    offset = 0
    us, meas, mask = [], [], []
    delay = int(rig.sensor.delay_samples)
    for i, log in enumerate(logs):
        n = log.n
        cuts = list(range(0, n, seg))
        if len(cuts) > 1 and n - cuts[-1] < seg // 2:
            cuts.pop()
        for j, c in enumerate(cuts):
            end = cuts[j + 1] if j + 1 < len(cuts) else n
            starts.append(offset + c)
            lengths.append(end - c)
            owner.append(i)
        us.append(delayed(log.u, delay))
        m = np.zeros((n, N_OUT))
        w = np.zeros((n, N_OUT))
        m[:, 0], w[:, 0] = log.y, 1.0
        if log.has_pressures:
            m[:, 1], m[:, 2] = log.p1, log.p2
            w[:, 1:] = 1.0
        meas.append(m)
        mask.append(w)
        offset += n
    need = SEGMENTS_PER_PARAM * len(params) + 2
    if len(starts) < need:
        total = sum(log.duration for log in logs)
        raise LogError(
            f"{', '.join(log.source for log in logs)}: {total:.3g} s of log give "
            f"{len(starts)} segments of {seg * ts:.3g} s; {len(params)} parameters need at "
            f"least {need} ({need * seg * ts:.3g} s): record a longer log, pass fewer "
            "--params or shorter --segment"
        )
    lag = rig.plant.motor_time_constant > 0 or any(p.name == "motor_time_constant" for p in params)
    prob = Problem(
        rig=rig,
        params=params,
        logs=logs,
        segment_samples=seg,
        sample_time=ts,
        substeps=substeps,
        u=np.ascontiguousarray(np.concatenate(us)),
        meas=np.concatenate(meas),
        mask=np.concatenate(mask),
        starts=np.array(starts, dtype=np.int64),
        lengths=np.array(lengths, dtype=np.int64),
        log_of_segment=np.array(owner, dtype=np.int64),
        lag=lag,
        workers=workers or min(4, os.cpu_count() or 1),
    )
    prob.sigma = initial_sigma(prob)
    return prob


def initial_sigma(prob: Problem) -> np.ndarray:
    """Noise level per channel from the data: white-noise part of the second difference.

    The angle's is at least the encoder's quantisation (q/√12); the pressures' at least
    :data:`PRESSURE_SIGMA_FLOOR`.
    """
    counts = prob.rig.sensor.counts_per_rev
    quantum = 2 * math.pi / counts if counts > 0 else 0.0
    floors = np.array([max(quantum / math.sqrt(12), 1e-7), PRESSURE_SIGMA_FLOOR, 1e3])
    sigma = floors.copy()
    for c in range(N_OUT):
        if prob.mask[:, c].any():
            d2 = np.diff(prob.meas[:, c], 2)
            mad = float(np.median(np.abs(d2 - np.median(d2)))) * 1.4826
            sigma[c] = max(floors[c], mad / math.sqrt(6.0))
    return sigma


def slope(y: np.ndarray, k: int, half: int, ts: float) -> float:
    """Least-squares slope of ``y`` around sample ``k`` over ±half samples [unit/s]."""
    lo, hi = max(0, k - half), min(len(y), k + half + 1)
    if hi - lo < 3:
        return 0.0
    t = np.arange(lo, hi) * ts
    return float(np.polyfit(t, y[lo:hi], 1)[0])


def initial_states(prob: Problem, pvec: np.ndarray) -> np.ndarray:
    """A first guess of each segment's initial state, chained along each log.

    Angle from the log, speed from a local slope, pressures from the log where measured,
    else from the replay of the segment before (the first from rest with the load held);
    pump speed from the command.
    """
    x0 = np.zeros((prob.n_segments, 5))
    half = max(2, round(0.01 / prob.sample_time))
    plant = prob.rig.plant
    prev_end = None
    y = prob.meas[:, 0]
    for s, (start, length) in enumerate(zip(prob.starts, prob.lengths, strict=True)):
        first = s == 0 or prob.log_of_segment[s] != prob.log_of_segment[s - 1]
        x = initial_state(plant, float(y[start])) if first else prev_end.copy()
        x[0] = y[start]
        x[1] = slope(y[start : start + length], 0, half, prob.sample_time)
        if prob.mask[start, 1]:
            x[2], x[3] = prob.meas[start, 1], prob.meas[start, 2]
        x[4] = prob.u[start]
        x0[s] = x
        one = np.empty((len(prob.u), N_OUT))
        status = np.zeros(1, dtype=np.int64)
        replay_segments(
            pvec, prob.u, np.array([start]), np.array([length]), x[None, :],
            prob.sample_time, prob.substeps, one, status, np.empty((1, 5)),
        )  # fmt: skip
        last = start + length - 1
        prev_end = x.copy()
        prev_end[2], prev_end[3] = one[last, 1], one[last, 2]
    return x0


@dataclass
class FitState:
    """Where the search is: ln-parameters, segment states, residual and cost."""

    ln: np.ndarray
    x0: np.ndarray
    out: np.ndarray
    res: np.ndarray
    cost: float
    seg_cost: np.ndarray


@dataclass
class FitResult:
    """The end of a search: the state, its Jacobian blocks and the iteration count."""

    state: FitState
    ja: np.ndarray  # (n_par, N, 3) d residual / d ln-parameter
    jb: np.ndarray  # (n_states, N, 3) d residual / d own segment's initial state
    iterations: int
    evaluations: int
    converged: bool
    history: list[float]


class Fitter:
    """Levenberg-Marquardt over (ln-parameters, segment states) with a Schur solve."""

    def __init__(self, prob: Problem, fixed: dict[str, float] | None = None, progress=None):
        self.prob = prob
        self.progress = progress
        self.fixed = fixed or {}
        lo_hi = np.array([p.ln_bounds() for p in prob.params]).reshape(-1, 2)
        self.lo, self.hi = lo_hi[:, 0], lo_hi[:, 1]
        self.evaluations = 0
        self.seg_id = np.repeat(np.arange(prob.n_segments), prob.lengths)

    def evaluate(self, ln: np.ndarray, x0: np.ndarray) -> FitState | None:
        """Replay at (ln, x0); None if a segment broke (the step is then refused)."""
        st = self.evaluate_segments(ln, x0)
        return st if np.isfinite(st.seg_cost).all() else None

    def evaluate_segments(self, ln: np.ndarray, x0: np.ndarray) -> FitState:
        """Replay at (ln, x0); a broken segment gets an infinite cost."""
        self.evaluations += 1
        out, ok = self.prob.replay(self.prob.plant_vector(ln, self.fixed), x0)
        res = self.prob.residual(out)
        seg_cost = 0.5 * np.add.reduceat(np.sum(res * res, axis=1), self.prob.starts)
        seg_cost = np.where(ok & np.isfinite(seg_cost), seg_cost, np.inf)
        res[~np.isfinite(res)] = 0.0
        return FitState(ln.copy(), x0.copy(), out, res, float(np.sum(seg_cost)), seg_cost)

    def state_jacobian(self, st: FitState) -> np.ndarray:
        """d residual / d own segment's initial state, (m, N, 3), parameters held."""
        return self._columns(st, [])[1]

    def best_of(self, a: FitState, b: FitState) -> FitState:
        """Per segment, the states of whichever of two evaluations (same parameters) fits better."""
        better = a.seg_cost <= b.seg_cost
        rows = better[self.seg_id][:, None]
        seg_cost = np.where(better, a.seg_cost, b.seg_cost)
        return FitState(
            a.ln,
            np.where(better[:, None], a.x0, b.x0),
            np.where(rows, a.out, b.out),
            np.where(rows, a.res, b.res),
            float(np.sum(seg_cost)),
            seg_cost,
        )

    def carried_states(self, st: FitState) -> np.ndarray:
        """Each segment's start taken from the end of the segment before it (its replay at
        the current parameters and states); a log's first segment keeps its own."""
        prob = self.prob
        x_end = np.empty((prob.n_segments, 5))
        prob.replay(prob.plant_vector(st.ln, self.fixed), st.x0, x_end)
        self.evaluations += 1
        carried = st.x0.copy()
        follows = np.flatnonzero(prob.log_of_segment[1:] == prob.log_of_segment[:-1]) + 1
        carried[follows] = x_end[follows - 1]
        return carried

    def restart_segments(self, st: FitState) -> FitState:
        """Offer every segment two other starts, kept where they fit better after a
        refinement: the chained guess of :func:`initial_states` at the current parameters
        (angle from the log, speed from a local slope) and the end state of the segment
        before it (continuity, where that segment fits).

        A segment whose states settled where the replay sticks while the rig slid (a
        local minimum of its own) gets out of it this way; the others keep theirs. Near a
        reversal the log's local slope is a poor speed (noise, a few counts of motion);
        the previous segment's end state is usually in the right basin.
        """
        fresh = initial_states(self.prob, self.prob.plant_vector(st.ln, self.fixed))
        guess = self.best_of(
            self.evaluate_segments(st.ln, fresh),
            self.evaluate_segments(st.ln, self.carried_states(st)),
        )
        trial = self.refine_states(guess, iterations=3)
        return self.best_of(trial, st)

    def refine_states(self, st: FitState, iterations: int = 3) -> FitState:
        """Levenberg-Marquardt on the segment states alone, parameters held.

        With the parameters fixed the segments are independent, so every segment keeps its
        own damping and accepts or refuses its own step: a segment whose trial sticks
        where it should slide does not hold the others back.
        """
        m = self.prob.n_states
        lam = np.full(self.prob.n_segments, 1e-2)
        starts = self.prob.starts
        for _ in range(iterations):
            jb = self.state_jacobian(st)
            D = np.add.reduceat(np.einsum("ikc,jkc->kij", jb, jb), starts, axis=0)
            gb = np.add.reduceat(np.einsum("ikc,kc->ki", jb, st.res), starts, axis=0)
            db = np.sqrt(np.maximum(np.einsum("sii->si", D), 1e-30))
            Ds = D / (db[:, :, None] * db[:, None, :]) + (lam[:, None, None] + 1e-9) * np.eye(m)
            dx = -np.linalg.solve(Ds, (gb / db)[..., None])[..., 0] / db
            x_new = st.x0.copy()
            x_new[:, :m] += dx
            trial = self.evaluate_segments(st.ln, x_new)
            better = trial.seg_cost < st.seg_cost
            rows = better[self.seg_id]
            x0 = np.where(better[:, None], trial.x0, st.x0)
            out = np.where(rows[:, None], trial.out, st.out)
            res = np.where(rows[:, None], trial.res, st.res)
            seg_cost = np.where(better, trial.seg_cost, st.seg_cost)
            st = FitState(st.ln, x0, out, res, float(np.sum(seg_cost)), seg_cost)
            lam = np.where(better, np.maximum(lam * 0.3, 1e-9), lam * 6.0)
        return st

    def jacobian(self, st: FitState) -> tuple[np.ndarray, np.ndarray]:
        """Forward differences: one replay per parameter and one per state (all segments)."""
        return self._columns(st, range(len(self.prob.params)))

    def _columns(self, st: FitState, which) -> tuple[np.ndarray, np.ndarray]:
        prob = self.prob
        jobs = []
        for i in which:
            ln = st.ln.copy()
            ln[i] += LN_STEP
            jobs.append((ln, st.x0, LN_STEP))
        n = len(jobs)
        for d in range(prob.n_states):
            x0 = st.x0.copy()
            x0[:, d] += STATE_STEP[d]
            jobs.append((st.ln, x0, STATE_STEP[d]))

        def column(job):
            ln, x0, step = job
            out, _ = prob.replay(prob.plant_vector(ln, self.fixed), x0)
            col = (out - st.out) * prob.mask / prob.sigma / step
            col[~np.isfinite(col)] = 0.0
            return col

        with ThreadPoolExecutor(max_workers=prob.workers) as pool:
            cols = list(pool.map(column, jobs))
        self.evaluations += len(jobs)
        shape = st.out.shape
        ja = np.array(cols[:n]).reshape(n, *shape)
        return ja, np.array(cols[n:]).reshape(prob.n_states, *shape)

    def blocks(self, ja, jb, res):
        """Normal-equation blocks: A (n,n), B (S,n,m), D (S,m,m), ga (n,), gb (S,m)."""
        starts = self.prob.starts
        A = np.einsum("ikc,jkc->ij", ja, ja)
        ga = np.einsum("ikc,kc->i", ja, res)
        B = np.add.reduceat(np.einsum("ikc,jkc->kij", ja, jb), starts, axis=0)
        D = np.add.reduceat(np.einsum("ikc,jkc->kij", jb, jb), starts, axis=0)
        gb = np.add.reduceat(np.einsum("ikc,kc->ki", jb, res), starts, axis=0)
        return A, B, D, ga, gb

    def step(self, blocks, lam: float):
        """Damped Gauss-Newton step (dln, dx0) with Marquardt scaling, states eliminated."""
        A, B, D, ga, gb = blocks
        n, m = A.shape[0], D.shape[1]
        da = np.sqrt(np.maximum(np.diag(A), 1e-30))
        db = np.sqrt(np.maximum(np.einsum("sii->si", D), 1e-30))
        As = A / np.outer(da, da) + lam * np.eye(n)
        Bs = B / (da[None, :, None] * db[:, None, :])
        Ds = D / (db[:, :, None] * db[:, None, :]) + (lam + 1e-9) * np.eye(m)[None]
        gas, gbs = ga / da, gb / db
        Dinv = np.linalg.inv(Ds)
        BD = np.einsum("sim,smk->sik", Bs, Dinv)
        S = As - np.einsum("sik,sjk->ij", BD, Bs)
        rhs = -gas + np.einsum("sik,sk->i", BD, gbs)
        dln = np.linalg.solve(S, rhs) if n else np.zeros(0)
        dxs = -np.einsum("smk,sk->sm", Dinv, gbs + np.einsum("sim,i->sm", Bs, dln))
        return dln / da, dxs / db

    def run(
        self,
        ln0: np.ndarray,
        x0: np.ndarray,
        max_iter: int = 25,
        tol: float = 1e-5,
        refine: int = 6,
    ):
        """Minimise from (ln0, x0); returns a :class:`FitResult` at the best point.

        Each iteration: a Gauss-Newton step on the parameters with the states eliminated
        (Schur complement), the states then re-fitted segment by segment at the trial
        parameters (:meth:`refine_states`); the step is kept if the total cost fell, else
        the damping grows.
        """
        st = self.evaluate(np.clip(ln0, self.lo, self.hi), x0)
        if st is None:
            raise RuntimeError(
                "the replay of the log from the base rig broke (see the base rig and the log)"
            )
        st = self.refine_states(st, iterations=refine)
        lam, history, converged = 1e-2, [st.cost], False
        it = 0
        ja, jb = self.jacobian(st)
        n = len(self.prob.params)
        for iteration in range(1, max_iter + 1):
            it = iteration
            if n == 0:
                converged = True
                break
            blocks = self.blocks(ja, jb, st.res)
            accepted = False
            for _ in range(8):
                dln, dx = self.step(blocks, lam)
                ln_new = np.clip(st.ln + dln, self.lo, self.hi)
                moved = st.x0.copy()
                moved[:, : self.prob.n_states] += dx
                trial = self.best_of(
                    self.evaluate_segments(ln_new, moved), self.evaluate_segments(ln_new, st.x0)
                )
                trial = self.refine_states(trial, iterations=2)
                if np.isfinite(trial.cost) and trial.cost < st.cost:
                    accepted = True
                    break
                lam *= 5.0
            if not accepted:
                converged = True
                break
            drop = st.cost - trial.cost
            lam_used = lam
            step_size = float(np.max(np.abs(trial.ln - st.ln)))
            st = self.restart_segments(trial)
            history.append(st.cost)
            if self.progress is not None:
                self.progress(f"  iteration {it}: cost {st.cost:.6g}, step {step_size:.3g}")
            lam = max(lam * 0.3, 1e-7)
            ja, jb = self.jacobian(st)
            # Stop when a lightly damped step lowers the cost by less than tol (relative)
            # or by less than 1 (a chi-square change of 2: well inside any interval). A
            # small gain from a heavily damped step only means the step was cut short.
            if lam_used <= 0.1 and (drop < max(tol * st.cost, 1.0) or step_size < 1e-5):
                converged = True
                break
        return FitResult(st, ja, jb, it, self.evaluations, converged, history)


def reweight(prob: Problem, st: FitState) -> np.ndarray:
    """Noise level per channel from the residual RMS of a fit (floored as in initial_sigma)."""
    floors = initial_sigma(dataclasses.replace(prob, meas=np.zeros_like(prob.meas)))
    sigma = prob.sigma.copy()
    raw = (st.out - prob.meas) * prob.mask
    for c in range(N_OUT):
        if prob.mask[:, c].any():
            rms = float(np.sqrt(np.mean(raw[prob.mask[:, c] > 0, c] ** 2)))
            sigma[c] = max(rms, floors[c])
    return sigma


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> float:
    """100·(1 - ||y - ŷ|| / ||y - mean(y)||), as identification toolboxes define it."""
    den = float(np.linalg.norm(y - np.mean(y)))
    if den == 0.0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - yhat)) / den)


def states_only(prob: Problem, pvec_ln: np.ndarray, fixed: dict[str, float], max_iter=20):
    """Fit only the segment states with the parameters held (hold-out prediction)."""
    held = dataclasses.replace(prob, params=[])
    fixed_all = dict(fixed)
    fixed_all.update(
        {p.name: float(math.exp(v)) for p, v in zip(prob.params, pvec_ln, strict=True)}
    )
    fitter = Fitter(held, fixed_all)
    x0 = initial_states(held, held.plant_vector(np.zeros(0), fixed_all))
    st = fitter.evaluate_segments(np.zeros(0), x0)
    st = fitter.refine_states(st, iterations=max_iter)
    return st
