"""The global stage: where in the declared ranges the local search should start.

Levenberg-Marquardt (:mod:`ehakit.ident.fit`) converges in a few iterations from inside
the basin of the truth and crawls or stops in a local minimum from far outside it (a
leakage 100× off, friction 2× off). The global stage finds the basin:

1. a **coarse quasi-random scan** (scrambled Sobol points) of each parameter's scan range
   on a log scale (:attr:`ehakit.ident.space.IdentParam.scan`: whole decades for
   leakage, air, motor lag, deadband and delay; ×/÷ a small factor around the base for
   what a data sheet gives), plus the base rig itself;
2. each point scored by the **segment cost with the segment states profiled out** (the
   chained start guess, then a few Levenberg-Marquardt steps on the states), on a subset
   of the segments (runs of consecutive ones spread over the logs). All points run at
   once, as lane jobs of one replay; a point from which the replay breaks in some
   segment is a bad start and ranks after every point that does not break;
3. **Levenberg-Marquardt on the subset from the best few points** (multi-start); the best
   end point starts the fit on the whole log.

Why not CMA-ES: the segment cost is smooth once the states are fitted (the short segments
were chosen for that), so its difficulty from a far start is finding the basin, not a
rough surface; a scan does that with points that all run in one lane batch, where
CMA-ES's generations are sequential and spend most of their evaluations on what
Levenberg-Marquardt does in a few steps. Why not a finer scan: the points only need to
land in the basin (measured: see docs/identification.md, "From any start").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from ehakit.ident.fit import (
    STATE_BASIS,
    STATE_STEP,
    BadStart,
    Fitter,
    Problem,
    initial_states,
    move_states,
)

# Scan size by number of parameters (powers of two keep the Sobol points balanced).
SCAN_POINTS = {1: 16, 2: 32, 3: 32, 4: 64}
SCAN_POINTS_MANY = 128
# Segments of the subset: runs of RUN consecutive segments (chained start guesses work
# along a run), at most SUBSET segments in all.
RUN = 4
SUBSET = 32
# Points evaluated per replay call (bounds memory: jobs × rows × 3 floats).
BATCH = 32
# Multi-start: local searches on the subset from this many of the best points.
STARTS = 3


@dataclass
class Candidate:
    """A start point of the local search and how the global stage scored it."""

    ln: np.ndarray
    cost: float  # profiled segment cost on the subset (inf: the replay broke)
    broken: int  # segments of the subset in which the replay broke


def subset_segments(prob: Problem, size: int = SUBSET, run: int = RUN) -> np.ndarray:
    """Runs of ``run`` consecutive segments of one log, spread evenly over the logs."""
    S = prob.n_segments
    if size >= S:
        return np.arange(S)
    n_runs = max(1, size // run)
    heads = np.linspace(0, S - run, n_runs).round().astype(int)
    segs = []
    for h in heads:
        for s in range(h, h + run):
            if s == h or prob.follows[s]:
                segs.append(s)
            else:
                break
    return np.unique(np.array(segs, dtype=np.int64))


def scan_points(prob: Problem, ln0: np.ndarray, n_points: int | None = None, seed: int = 0):
    """The base start ``ln0`` and Sobol points of the scan ranges, ln-parameters (P, n)."""
    n = len(prob.params)
    if n == 0:
        return ln0[None]
    count = n_points or SCAN_POINTS.get(n, SCAN_POINTS_MANY)
    box = np.array([p.ln_scan(math.exp(v)) for p, v in zip(prob.params, ln0, strict=True)])
    unit = qmc.Sobol(d=n, scramble=True, seed=seed).random(count)
    points = box[:, 0] + unit * (box[:, 1] - box[:, 0])
    return np.vstack([ln0[None], points])


def profiled_costs(
    prob: Problem, lns: np.ndarray, fixed=None, iterations: int = 2
) -> tuple[np.ndarray, np.ndarray]:
    """Segment cost of each parameter row of ``lns`` with the segment states fitted:
    chained start guesses, then ``iterations`` damped Gauss-Newton steps per segment (all
    points and segments at once). Returns (cost (P,), broken segments (P,))."""
    costs = np.empty(len(lns))
    broken = np.empty(len(lns), dtype=np.int64)
    for a in range(0, len(lns), BATCH):
        c, b = _profile_batch(prob, lns[a : a + BATCH], fixed, iterations)
        costs[a : a + BATCH], broken[a : a + BATCH] = c, b
    return costs, broken


def _profile_batch(prob: Problem, lns, fixed, iterations):
    m = prob.n_states
    P, S = len(lns), prob.n_segments
    starts = prob.starts
    x0 = initial_states(prob, lns, fixed)  # (P, S, 5)
    res, seg_cost, _ = _costs(prob, lns, x0, fixed)
    lam = np.full((P, S), 1e-2)
    for _ in range(iterations):
        # Base and one perturbed job per state, for every point.
        lns_j = np.repeat(lns, m, axis=0)
        x_j = np.repeat(x0, m, axis=0)
        for d in range(m):
            x_j[d::m] += STATE_STEP[d] * STATE_BASIS[d]
        rep = prob.replay(lns_j, x_j, fixed)
        cols = (prob.residual(rep.out) - res.repeat(m, axis=0)) / np.tile(STATE_STEP[:m], P)[
            :, None, None
        ]
        cols[~np.isfinite(cols)] = 0.0
        jb = cols.reshape(P, m, *cols.shape[1:])  # (P, m, R, 3)
        D = np.add.reduceat(np.einsum("pikc,pjkc->pkij", jb, jb), starts, axis=1)
        gb = np.add.reduceat(np.einsum("pikc,pkc->pki", jb, res), starts, axis=1)
        db = np.sqrt(np.maximum(np.einsum("psii->psi", D), 1e-30))
        Ds = D / (db[..., :, None] * db[..., None, :]) + (lam[..., None, None] + 1e-9) * np.eye(m)
        dx = -np.linalg.solve(Ds, (gb / db)[..., None])[..., 0] / db
        trial = move_states(x0, dx, prob.pressure_range)
        res_t, cost_t, _ = _costs(prob, lns, trial, fixed)
        better = cost_t < seg_cost
        x0 = np.where(better[..., None], trial, x0)
        rows = np.repeat(better, prob.lengths, axis=1)[..., None]
        res = np.where(rows, res_t, res)
        seg_cost = np.where(better, cost_t, seg_cost)
        lam = np.where(better, np.maximum(lam * 0.3, 1e-9), lam * 6.0)
    broken = np.sum(~np.isfinite(seg_cost), axis=1)
    return np.where(broken == 0, seg_cost.sum(axis=1), np.inf), broken


def _costs(prob: Problem, lns, x0, fixed):
    """Weighted residuals (P, R, 3), segment costs (P, S) and end states (P, S, 5)."""
    rep = prob.replay(lns, x0, fixed)
    res = prob.residual(rep.out)
    seg_cost = 0.5 * np.add.reduceat(np.sum(res * res, axis=2), prob.starts, axis=1)
    seg_cost = np.where(rep.ok & np.isfinite(seg_cost), seg_cost, np.inf)
    res[~np.isfinite(res)] = 0.0
    return res, seg_cost, rep.x_end


def global_start(
    prob: Problem, ln0: np.ndarray, fixed=None, progress=None, n_points: int | None = None
) -> tuple[np.ndarray, list[Candidate]]:
    """The start of the local search on the whole problem, and the scan's candidates
    (best first). Raises :class:`BadStart` if the replay breaks from every point."""
    say = progress or (lambda _t: None)
    sub = prob.subset(subset_segments(prob))
    points = scan_points(prob, ln0, n_points)
    costs, broken = profiled_costs(sub, points, fixed)
    order = np.lexsort((costs, broken))
    cands = [Candidate(points[i], float(costs[i]), int(broken[i])) for i in order]
    say(
        f"global stage: {len(points)} starts scored on {sub.n_segments} segments; best "
        f"cost {cands[0].cost:.4g} (base rig: {costs[0]:.4g}); "
        f"{int(np.sum(broken > 0))} break the replay"
    )
    best_ln, best_cost = None, math.inf
    tried = 0
    for c in cands:
        if tried == STARTS or c.broken:
            break
        tried += 1
        fitter = Fitter(sub, fixed)
        try:
            r = fitter.run(c.ln, initial_states(sub, c.ln[None], fixed)[0], max_iter=8)
        except BadStart:
            continue
        if r.state.cost < best_cost:
            best_ln, best_cost = r.state.ln, r.state.cost
    if best_ln is None:
        raise BadStart(
            f"the replay breaks from all {len(points)} starts of the global stage (the "
            "base rig and every scanned point): the log and the rig's model do not agree "
            "(check the units, the load and the base rig)"
        )
    say(f"  multi-start on the subset: best cost {best_cost:.4g} from {tried} starts")
    return best_ln, cands
