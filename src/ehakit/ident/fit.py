"""Grey-box output-error identification by multiple shooting (Levenberg-Marquardt).

The measured angle (and the chamber pressures, where logged) are compared with an
open-loop replay of the logged command (:mod:`ehakit.ident.replay`). The log is cut into
short segments (0.2 s by default), each replayed from its own initial state
``[theta, omega, P1, P2]`` (plus the pump speed if the motor has a lag); those states are
estimated with the parameters. Why this and not one long simulation:

* the EHA integrates: any error in pump displacement or leakage makes a long open-loop
  replay drift away from the log, so the cost of one long simulation has narrow valleys
  and local minima; over a short segment the drift stays small and the cost is close to
  quadratic in the parameters;
* friction makes the plant stick: a replay that sticks where the rig slid (or the other
  way) is wrong for the rest of the run; a segment restarts from a fitted state;
* segments are independent given their initial states, so the Jacobian is block-sparse:
  the parameter columns are dense, each segment's state columns touch only its own rows.
  The normal equations are solved by eliminating the states segment by segment (Schur
  complement), so 300 segments × 4 states cost little more than the parameters do.

Every replay of a step (a Jacobian's columns, a trial's two start choices) runs as jobs of
one lane batch (:class:`ehakit.ident.replay.Replayer`). The residual is weighted per
channel by its noise level (first from the data, then from the residuals of a first
fit); parameters are searched as ``ln(value)`` inside their bounds (projected steps).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ehakit.ident.logs import Log, LogError
from ehakit.ident.replay import N_OUT, Replay, Replayer, delayed
from ehakit.ident.space import LOG, IdentParam
from ehakit.params.rig import Rig
from ehakit.plant import initial_state, pack_plant

# Finite-difference steps: ln-parameters, and per state coordinate (STATE_BASIS).
LN_STEP = 1e-5
STATE_STEP = np.array([1e-6, 1e-4, 50.0, 50.0, 1e-2])
# The segment states are fitted in the coordinates angle, speed, load pressure P1 - P2,
# pressure level (P1 + P2)/2 and pump speed: row d is coordinate d's direction in
# [theta, omega, P1, P2, n]. The angle sees the chambers almost only through their
# difference and the level only weakly (stiffness, valves); in P1, P2 the two mix and the
# damped steps on an angle-only log crawl (measured: the states of a segment cost took 12
# steps to settle where they now take 3; docs/identification.md).
STATE_BASIS = np.array(
    [
        [1.0, 0.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.5, -0.5, 0.0],
        [0.0, 0.0, 1.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 0.0, 1.0],
    ]
)


def move_states(x0: np.ndarray, dx: np.ndarray, p_range: tuple[float, float]) -> np.ndarray:
    """``x0`` (..., 5) moved by ``dx`` (..., m) in the state coordinates (non-finite: 0),
    the chamber pressures kept in ``p_range`` [Pa abs].

    A pressure below the vapour pressure is clamped to it by the first integration step,
    so every such start replays alike: left free, an angle-only log's pressure states
    wander there (measured: segment means of -16 GPa) and sit on a flat cost.
    """
    dx = np.where(np.isfinite(dx), dx, 0.0)
    x = x0 + dx @ STATE_BASIS[: dx.shape[-1]]
    x[..., 2:4] = np.clip(x[..., 2:4], *p_range)
    return x


# Smallest noise levels assumed for weighting: pressure sensor resolution [Pa].
PRESSURE_SIGMA_FLOOR = 1e3
# Each parameter needs data from several independent segments.
SEGMENTS_PER_PARAM = 2
# Segments whose cost exceeds this multiple of the median are offered fresh starts, and,
# without pressure sensors, their start with the load pressure moved by these [Pa].
RESTART_FACTOR = 2.0
LOAD_PRESSURE_TRIALS = (-1e6, -3e5, -1e5, 1e5, 3e5, 1e6)


def segment_rows(starts: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """The indices ``starts[s] .. starts[s] + lengths[s] - 1`` of every segment, in order."""
    if len(starts) == 0:
        return np.zeros(0, dtype=np.int64)
    return np.concatenate([np.arange(a, a + n) for a, n in zip(starts, lengths, strict=True)])


class BadStart(RuntimeError):
    """The replay breaks from these parameters (a start the search cannot use)."""


@dataclass
class Problem:
    """The data of one identification: logs stacked, segmented, weighted.

    Rows of ``meas``/``mask`` (and of every replay's output) are the segments' samples in
    segment order; segment s covers rows ``starts[s] .. starts[s] + lengths[s] - 1``.
    """

    rig: Rig
    params: list[IdentParam]
    logs: list[Log]
    segment_samples: int
    sample_time: float
    substeps: int
    replayer: Replayer
    meas: np.ndarray  # (R, 3) measured angle, P1, P2 (0 where not measured)
    mask: np.ndarray  # (R, 3) 1 where measured
    log_of_segment: np.ndarray
    follows: np.ndarray  # (S,) bool: segment s starts where segment s-1 of its log ended
    lag: bool  # the pump speed is a state (motor lag > 0 for some parameter value)
    delay_default: float = 0.0  # the logs' mean actuation delay [s] (send_ms; else 0)
    sigma: np.ndarray = field(default_factory=lambda: np.ones(N_OUT))  # channel weights
    noise: np.ndarray = field(default_factory=lambda: np.ones(N_OUT))  # sensors', from data

    @property
    def lengths(self) -> np.ndarray:
        return self.replayer.lengths

    @property
    def starts(self) -> np.ndarray:
        """First row of each segment."""
        return np.concatenate([[0], np.cumsum(self.lengths)[:-1]]).astype(np.int64)

    @property
    def pressure_range(self) -> tuple[float, float]:
        """Chamber pressures a segment may start at [Pa abs]: vapour pressure to the relief
        valve fully open."""
        p = self.rig.plant
        return p.p_vapour, p.p_tank + p.relief_setting + p.relief_override

    @property
    def n_states(self) -> int:
        """Fitted initial states per segment."""
        return 5 if self.lag else 4

    @property
    def n_segments(self) -> int:
        return len(self.lengths)

    @property
    def u(self) -> np.ndarray:
        """The applied command at each row [rad/s]."""
        return self.replayer.u[self.sample_index]

    @property
    def sample_index(self) -> np.ndarray:
        """Index of each row in the stacked logs."""
        return segment_rows(self.replayer.starts, self.replayer.lengths)

    def values(self, ln_values, fixed: dict[str, float] | None = None) -> dict[str, float]:
        """The parameters' values ``exp(ln_values)``, then the fixed ones."""
        values = {p.name: float(math.exp(v)) for p, v in zip(self.params, ln_values, strict=True)}
        values.update(fixed or {})
        return values

    def job(self, ln_values, fixed=None) -> tuple[np.ndarray, float]:
        """Packed plant and mean actuation delay [s] for these parameter values."""
        values = self.values(ln_values, fixed)
        delay = values.pop("actuation_delay", self.delay_default)
        return pack_plant(dataclasses.replace(self.rig.plant, **values)), delay

    def plant_vector(self, ln_values, fixed=None) -> np.ndarray:
        """Packed plant for these parameter values."""
        return self.job(ln_values, fixed)[0]

    def replay(self, lns, x0, fixed=None) -> Replay:
        """Replay every segment for each row of ``lns`` (J, n) with starts ``x0``
        ((J, S, 5), or (S, 5) shared)."""
        jobs = [self.job(ln, fixed) for ln in np.atleast_2d(lns)]
        pvecs = np.stack([j[0] for j in jobs])
        return self.replayer.run(pvecs, x0, np.array([j[1] for j in jobs]))

    def residual(self, out: np.ndarray) -> np.ndarray:
        """Weighted residual (..., R, 3): (simulated - measured)/sigma where measured, else 0."""
        return (out - self.meas) * self.mask / self.sigma

    def subset(self, segments) -> Problem:
        """The same problem on some of its segments (in the order given)."""
        segs = np.asarray(segments, dtype=np.int64)
        rows = segment_rows(self.starts[segs], self.lengths[segs])
        r = self.replayer
        sub = dataclasses.replace(r, starts=r.starts[segs], lengths=r.lengths[segs])
        follows = np.zeros(len(segs), dtype=bool)
        follows[1:] = (np.diff(segs) == 1) & self.follows[segs[1:]]
        return dataclasses.replace(
            self,
            replayer=sub,
            meas=self.meas[rows],
            mask=self.mask[rows],
            log_of_segment=self.log_of_segment[segs],
            follows=follows,
        )


def build_problem(
    logs: list[Log],
    rig: Rig,
    params: list[IdentParam],
    segment_s: float = 0.2,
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
    params = [p.within(ts) for p in params]
    h = rig.timing.sample_time / rig.timing.substeps
    substeps = max(1, round(ts / h))
    seg = max(10, round(segment_s / ts))
    starts, lengths, owner, follows = [], [], [], []
    offset = 0
    us, prev, delays, meas, mask = [], [], [], [], []
    delay_samples = int(rig.sensor.delay_samples)
    sends = [log.send for log in logs if log.send is not None]
    # The logs' mean actuation delay, a command sent after the next deadline (a stall) as
    # one sent at the end of its sample (the replay's delay stays within the sample).
    delay_default = float(np.mean(np.minimum(np.concatenate(sends), ts))) if sends else 0.0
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
            follows.append(j > 0)
        u = delayed(log.u, delay_samples)
        before = log.u_before if delay_samples == 0 else 0.0
        us.append(u)
        prev.append(np.concatenate([[before], u[:-1]]))
        jitter = np.zeros(n) if log.send is None else log.send - delay_default
        delays.append(jitter)
        m = np.zeros((n, N_OUT))
        w = np.zeros((n, N_OUT))
        m[:, 0], w[:, 0] = log.y, 1.0
        if log.has_pressures:
            m[:, 1], m[:, 2] = log.p1, log.p2
            w[:, 1:] = 1.0
        if log.valid is not None:  # filled-in ticks and late readings measure nothing
            w[~log.valid] = 0.0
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
    replayer = Replayer(
        u=np.concatenate(us),
        u_prev=np.concatenate(prev),
        delay=np.concatenate(delays),
        starts=np.array(starts, dtype=np.int64),
        lengths=np.array(lengths, dtype=np.int64),
        ts=ts,
        substeps=substeps,
        workers=workers,
    )
    prob = Problem(
        rig=rig,
        params=params,
        logs=logs,
        segment_samples=seg,
        sample_time=ts,
        substeps=substeps,
        replayer=replayer,
        meas=np.concatenate(meas),
        mask=np.concatenate(mask),
        log_of_segment=np.array(owner, dtype=np.int64),
        follows=np.array(follows, dtype=bool),
        lag=lag,
        delay_default=delay_default,
    )
    prob.noise = initial_sigma(prob)
    prob.sigma = prob.noise.copy()
    return prob


def noise_floors(prob: Problem) -> np.ndarray:
    """The smallest noise level per channel: the encoder's quantisation (q/√12) for the
    angle, :data:`PRESSURE_SIGMA_FLOOR` for the pressures."""
    counts = prob.rig.sensor.counts_per_rev
    q = 2 * math.pi / counts if counts > 0 else 1e-6
    return np.array([q / math.sqrt(12.0), PRESSURE_SIGMA_FLOOR, PRESSURE_SIGMA_FLOOR])


def initial_sigma(prob: Problem) -> np.ndarray:
    """Noise level per channel from the data: the white-noise part of the second
    difference (its RMS over √6, the largest 0.1 % left out: reversals and glitches), at
    least :func:`noise_floors`.

    Not a median-based spread: a quantised reading's second differences take a few
    values, multiples of the encoder's count, and their median absolute deviation jumps
    between them (measured on a 20-s log with 0.3 mrad noise: 3.80e-4 rad from the MAD,
    3.12e-4 from the RMS, 3.13e-4 true).
    """
    sigma = noise_floors(prob)
    for c in range(N_OUT):
        if prob.mask[:, c].any():
            d2 = np.abs(np.diff(prob.meas[:, c], 2))
            if d2.size < 10:
                continue
            kept = d2[d2 <= np.quantile(d2, 0.999)]
            sigma[c] = max(sigma[c], math.sqrt(float(np.mean(kept**2)) / 6.0))
    return sigma


def local_slopes(y: np.ndarray, at: np.ndarray, half: int, ts: float) -> np.ndarray:
    """Least-squares slope of ``y`` over samples ``at .. at + 2·half`` [unit/s] (forward
    windows, clipped at the end of ``y``)."""
    out = np.zeros(len(at))
    for i, k in enumerate(at):
        hi = min(len(y), k + 2 * half + 1)
        if hi - k >= 3:
            t = np.arange(hi - k) * ts
            out[i] = np.polyfit(t, y[k:hi], 1)[0]
    return out


def initial_states(prob: Problem, lns, fixed=None, passes: int = 2) -> np.ndarray:
    """A first guess of each segment's initial state for each parameter row of ``lns``
    ((J, n) -> (J, S, 5)).

    Angle from the log, speed from a local slope, pump speed from the command; pressures
    from the log where measured, else carried from the replayed end of the segment before
    (a log's first segment from rest with the load held): every segment starts at rest,
    then ``passes`` replays of all segments at once each carry the pressures one segment
    further along the log (the pressures forget their start within a segment or two).
    """
    lns = np.atleast_2d(lns)
    n_jobs = len(lns)
    starts = prob.starts
    y = prob.meas[:, 0]
    half = max(2, round(0.01 / prob.sample_time))
    x = np.stack([initial_state(prob.rig.plant, float(y[a])) for a in starts])
    x[:, 1] = local_slopes(y, starts, half, prob.sample_time)
    x[:, 4] = prob.replayer.u[prob.replayer.starts]
    measured = prob.mask[starts, 1] > 0
    x[measured, 2] = prob.meas[starts[measured], 1]
    x[measured, 3] = prob.meas[starts[measured], 2]
    x0 = np.repeat(x[None], n_jobs, 0)
    carry = np.flatnonzero(prob.follows & ~measured)
    for _ in range(passes if carry.size else 0):
        rep = prob.replay(lns, x0, fixed)
        x0[:, carry, 2:4] = rep.x_end[:, carry - 1, 2:4]
    return x0


@dataclass
class FitState:
    """Where the search is: ln-parameters, segment states, residual and cost."""

    ln: np.ndarray
    x0: np.ndarray  # (S, 5)
    out: np.ndarray  # (R, 3)
    res: np.ndarray  # (R, 3)
    cost: float
    seg_cost: np.ndarray  # (S,), inf where the segment broke
    x_end: np.ndarray  # (S, 5) each segment's replayed state after its last sample


@dataclass
class FitResult:
    """The end of a search: the state, its Jacobian blocks and the iteration count."""

    state: FitState
    ja: np.ndarray  # (n_par, R, 3) d residual / d ln-parameter
    jb: np.ndarray  # (n_states, R, 3) d residual / d own segment's initial state
    iterations: int
    evaluations: int
    converged: bool
    history: list[float]


class Fitter:
    """Levenberg-Marquardt over (ln-parameters, segment states) with a Schur solve.

    ``evaluations`` counts replays of the whole problem (one job over every segment).
    """

    def __init__(self, prob: Problem, fixed: dict[str, float] | None = None, progress=None):
        self.prob = prob
        self.progress = progress
        self.fixed = fixed or {}
        lo_hi = np.array([p.ln_bounds() for p in prob.params]).reshape(-1, 2)
        self.lo, self.hi = lo_hi[:, 0], lo_hi[:, 1]
        self.evaluations = 0.0
        self.seg_id = np.repeat(np.arange(prob.n_segments), prob.lengths)

    # -- replays -----------------------------------------------------------------------

    def evaluate_many(self, lns, x0s) -> list[FitState]:
        """Replay at each (ln, x0) pair in one lane batch; a broken segment costs inf."""
        lns = np.atleast_2d(lns)
        rep = self.prob.replay(lns, x0s, self.fixed)
        self.evaluations += len(lns)
        states = []
        x0s = np.broadcast_to(x0s, (len(lns), *np.shape(x0s)[-2:]))
        for j in range(len(lns)):
            states.append(self._state(lns[j], x0s[j], rep.out[j], rep.ok[j], rep.x_end[j]))
        return states

    def evaluate(self, ln, x0) -> FitState:
        """Replay at (ln, x0); a broken segment gets an infinite cost."""
        return self.evaluate_many(np.asarray(ln)[None], np.asarray(x0)[None])[0]

    def _state(self, ln, x0, out, ok, x_end) -> FitState:
        res = self.prob.residual(out)
        seg_cost = 0.5 * np.add.reduceat(np.sum(res * res, axis=1), self.prob.starts)
        seg_cost = np.where(ok & np.isfinite(seg_cost), seg_cost, np.inf)
        res[~np.isfinite(res)] = 0.0
        return FitState(
            np.array(ln, dtype=float), np.array(x0), out, res, float(np.sum(seg_cost)),
            seg_cost, x_end,
        )  # fmt: skip

    def columns(self, st: FitState, params: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Forward differences in one lane batch: d residual / d ln-parameter (one job per
        parameter, if ``params``) and d residual / d own segment's state (one job per
        state, all segments perturbed together: they are independent)."""
        prob = self.prob
        m = prob.n_states
        n = len(prob.params) if params else 0
        lns = np.repeat(st.ln[None], n + m, 0)
        x0s = np.repeat(st.x0[None], n + m, 0)
        steps = np.empty(n + m)
        for i in range(n):
            lns[i, i] += LN_STEP
            steps[i] = LN_STEP
        for d in range(m):
            x0s[n + d] += STATE_STEP[d] * STATE_BASIS[d]
            steps[n + d] = STATE_STEP[d]
        rep = prob.replay(lns, x0s, self.fixed)
        self.evaluations += n + m
        cols = (rep.out - st.out) * prob.mask / prob.sigma / steps[:, None, None]
        cols[~np.isfinite(cols)] = 0.0
        return cols[:n], cols[n:]

    def jacobian(self, st: FitState) -> tuple[np.ndarray, np.ndarray]:
        """(d res / d ln-parameters, d res / d own segment's states)."""
        return self.columns(st, params=True)

    # -- segment states ------------------------------------------------------------------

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
            np.where(better[:, None], a.x_end, b.x_end),
        )

    def carried_states(self, st: FitState) -> np.ndarray:
        """Each segment's start taken from the replayed end of the segment before it (at
        the current parameters and states); a log's first segment keeps its own."""
        carried = st.x0.copy()
        follows = np.flatnonzero(self.prob.follows)
        carried[follows] = st.x_end[follows - 1]
        return carried

    def sweep(self, st: FitState) -> FitState:
        """One forward pass along each log: segment s is offered the replayed end state of
        segment s-1 (as it stands after s-1's own turn), whole or with s's own angle and
        speed, and keeps the better of those and its own start.

        The chamber pressures' level is slow (leakage and valves set it over seconds) and
        an angle-only log hardly shows it within one segment, so a segment left to
        itself can settle at a level the rig never had; carried along the log, a level
        that fits spreads through every segment in one pass (in order, one small replay
        per segment).
        """
        prob = self.prob
        pvec, delay = prob.job(st.ln, self.fixed)
        P, D = np.stack([pvec, pvec]), np.array([delay, delay])
        x0, x_end, seg_cost = st.x0.copy(), st.x_end.copy(), st.seg_cost.copy()
        out, res = st.out.copy(), st.res.copy()
        starts, lengths = prob.starts, prob.lengths
        for s in np.flatnonzero(prob.follows):
            carried = x_end[s - 1]
            hybrid = carried.copy()
            hybrid[:2] = x0[s, :2]
            rep = prob.replayer.run(P, np.stack([carried, hybrid])[:, None, :], D, segments=[s])
            a, b = starts[s], starts[s] + lengths[s]
            r = (rep.out - prob.meas[a:b]) * prob.mask[a:b] / prob.sigma
            c = 0.5 * np.sum(r * r, axis=(1, 2))
            c[~(rep.ok[:, 0] & np.isfinite(c))] = np.inf
            j = int(np.argmin(c))
            if c[j] < seg_cost[s]:
                x0[s] = (carried, hybrid)[j]
                x_end[s], seg_cost[s] = rep.x_end[j, 0], c[j]
                out[a:b], res[a:b] = rep.out[j], r[j]
        self.evaluations += 2
        return FitState(st.ln, x0, out, res, float(np.sum(seg_cost)), seg_cost, x_end)

    def restart_segments(self, st: FitState) -> FitState:
        """Offer the segments that fit worst (cost above RESTART_FACTOR × the median, or
        broken; at most a quarter of them) other starts, kept where they fit better after
        a refinement: a fresh guess (angle and a local slope from the log, pressures
        measured or carried from the segment before), the replayed end state of the
        segment before (continuity) and, without pressure sensors, their own start with
        the load pressure moved by each of LOAD_PRESSURE_TRIALS.

        A segment whose states settled where the replay sticks while the rig slid (a
        local minimum of its own) gets out of it this way; the others keep theirs. Near a
        reversal the log's local slope is a poor speed (noise, a few counts of motion);
        the previous segment's end state is usually in the right basin.
        """
        prob = self.prob
        if prob.mask[:, 1].sum() < len(prob.mask):  # some segments without pressures
            st = self.sweep(st)
        cost = st.seg_cost
        finite = np.isfinite(cost)
        if not finite.any():
            bad = np.arange(prob.n_segments)
        else:
            med = float(np.median(cost[finite]))
            worst = np.argsort(-np.where(finite, cost, np.inf))[: max(1, prob.n_segments // 4)]
            bad = np.union1d(
                np.flatnonzero(~finite), worst[cost[worst] > RESTART_FACTOR * med]
            ).astype(np.int64)
        if bad.size == 0:
            return st
        carried = self.carried_states(st)
        fresh = initial_states(prob, st.ln[None], self.fixed, passes=0)[0]
        chained = prob.follows & (prob.mask[prob.starts, 1] == 0)
        fresh[chained, 2:4] = carried[chained, 2:4]
        starts = [fresh[bad], carried[bad]]
        unmeasured = prob.mask[prob.starts[bad], 1] == 0
        for dpl in LOAD_PRESSURE_TRIALS if unmeasured.any() else ():
            # Where the shaft sticks the angle says nothing of the load pressure until it
            # breaks away; a start whose pressure is off breaks away at the wrong time.
            shifted = st.x0[bad].copy()
            shifted[unmeasured] = move_states(
                shifted[unmeasured], np.array([[0.0, 0.0, dpl]]), prob.pressure_range
            )
            starts.append(shifted)
        sub = Fitter(prob.subset(bad), self.fixed)
        tries = sub.evaluate_many(np.repeat(st.ln[None], len(starts), 0), np.stack(starts))
        best = tries[0]
        for t in tries[1:]:
            best = sub.best_of(best, t)
        trial = sub.refine_states(best, iterations=3)
        self.evaluations += sub.evaluations * len(bad) / prob.n_segments
        return self.merge(st, trial, bad)

    def merge(self, st: FitState, part: FitState, segs: np.ndarray) -> FitState:
        """``st`` with the segments ``segs`` taken from ``part`` (a fit of those segments,
        same parameters) where ``part`` fits them better."""
        better = part.seg_cost < st.seg_cost[segs]
        if not better.any():
            return st
        prob = self.prob
        take = segs[better]
        rows = segment_rows(prob.starts[take], prob.lengths[take])
        sub_starts = np.concatenate([[0], np.cumsum(prob.lengths[segs])[:-1]])
        sub_rows = segment_rows(sub_starts[better], prob.lengths[take])
        x0, x_end, seg_cost = st.x0.copy(), st.x_end.copy(), st.seg_cost.copy()
        out, res = st.out.copy(), st.res.copy()
        x0[take], x_end[take], seg_cost[take] = (
            part.x0[better],
            part.x_end[better],
            part.seg_cost[better],
        )
        out[rows], res[rows] = part.out[sub_rows], part.res[sub_rows]
        return FitState(st.ln, x0, out, res, float(np.sum(seg_cost)), seg_cost, x_end)

    def refine_states(self, st: FitState, iterations: int = 3) -> FitState:
        """Levenberg-Marquardt on the segment states alone, parameters held.

        With the parameters fixed the segments are independent, so every segment keeps its
        own damping and accepts or refuses its own step: a segment whose trial sticks
        where it should slide does not hold the others back.
        """
        m = self.prob.n_states
        lam = np.full(self.prob.n_segments, 1e-2)
        for _ in range(iterations):
            _, jb = self.columns(st, params=False)
            D, gb = self.state_blocks(jb, st)
            db = np.sqrt(np.maximum(np.einsum("sii->si", D), 1e-30))
            Ds = D / (db[:, :, None] * db[:, None, :]) + (lam[:, None, None] + 1e-9) * np.eye(m)
            dx = -np.linalg.solve(Ds, (gb / db)[..., None])[..., 0] / db
            x_new = move_states(st.x0, dx, self.prob.pressure_range)
            trial = self.evaluate(st.ln, x_new)
            better = trial.seg_cost < st.seg_cost
            lam = np.where(better, np.maximum(lam * 0.3, 1e-9), lam * 6.0)
            st = self.best_of(trial, st) if better.any() else st
        return st

    def repair(self, st: FitState) -> FitState:
        """A start with broken segments: offer those segments fresh starts; raise
        :class:`BadStart` if some still break (the replay cannot follow the log from
        these parameters)."""
        if np.isfinite(st.cost):
            return st
        st = self.restart_segments(st)
        if not np.isfinite(st.cost):
            broken = int(np.sum(~np.isfinite(st.seg_cost)))
            raise BadStart(
                f"the replay breaks in {broken} of {self.prob.n_segments} segments from "
                "these parameters"
            )
        return st

    # -- normal equations ----------------------------------------------------------------

    def state_blocks(self, jb, st: FitState):
        """The states' normal-equation blocks D (S,m,m), gb (S,m)."""
        starts = self.prob.starts
        D = np.add.reduceat(np.einsum("ikc,jkc->kij", jb, jb), starts, axis=0)
        gb = np.add.reduceat(np.einsum("ikc,kc->ki", jb, st.res), starts, axis=0)
        return D, gb

    def blocks(self, ja, jb, st: FitState):
        """Normal-equation blocks: A (n,n), B (S,n,m), D (S,m,m), ga (n,), gb (S,m)."""
        starts = self.prob.starts
        A = np.einsum("ikc,jkc->ij", ja, ja)
        ga = np.einsum("ikc,kc->i", ja, st.res)
        B = np.add.reduceat(np.einsum("ikc,jkc->kij", ja, jb), starts, axis=0)
        D, gb = self.state_blocks(jb, st)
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
    ) -> FitResult:
        """Minimise from (ln0, x0); returns a :class:`FitResult` at the best point.

        Each iteration: a Gauss-Newton step on the parameters with the states eliminated
        (Schur complement), the states then re-fitted segment by segment at the trial
        parameters (:meth:`refine_states`); the step is kept if the total cost fell, else
        the damping grows. Raises :class:`BadStart` if the replay breaks from the start
        and fresh segment starts do not mend it.
        """
        st = self.repair(self.evaluate(np.clip(ln0, self.lo, self.hi), x0))
        st = self.refine_states(st, iterations=refine)
        lam, history, converged = 1e-2, [st.cost], False
        it = 0
        n = len(self.prob.params)
        ja, jb = self.jacobian(st)
        for iteration in range(1, max_iter + 1):
            it = iteration
            if n == 0:
                converged = True
                break
            blocks = self.blocks(ja, jb, st)
            accepted = False
            for _ in range(8):
                dln, dx = self.step(blocks, lam)
                ln_new = np.clip(st.ln + dln, self.lo, self.hi)
                moved = move_states(st.x0, dx, self.prob.pressure_range)
                a, b = self.evaluate_many(np.stack([ln_new, ln_new]), np.stack([moved, st.x0]))
                trial = self.refine_states(self.best_of(a, b), iterations=2)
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
                self.progress(
                    f"  iteration {it}: cost {st.cost:.6g}, step {step_size:.3g}, "
                    f"damping {lam_used:.2g}"
                )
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
    floors = noise_floors(prob)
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


def states_only(prob: Problem, ln_values: np.ndarray, fixed: dict[str, float], max_iter=20):
    """Fit only the segment states with the parameters held (hold-out prediction)."""
    held = dataclasses.replace(prob, params=[])
    fixed_all = prob.values(ln_values, fixed)
    fitter = Fitter(held, fixed_all)
    x0 = initial_states(held, np.zeros((1, 0)), fixed_all)[0]
    st = fitter.evaluate(np.zeros(0), x0)
    if not np.isfinite(st.cost):
        st = fitter.restart_segments(st)
    return fitter.refine_states(st, iterations=max_iter)


def log_params(params: list[IdentParam]) -> list[str]:
    """Names of the parameters that belong to the log, not the rig."""
    return [p.name for p in params if p.where == LOG]
