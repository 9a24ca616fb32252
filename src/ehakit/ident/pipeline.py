"""``identify``: logs + base rig -> identified rig, intervals, fit and hold-out scores.

Two stages. Stage 1 fits every requested parameter (then once more with the channel
weights re-estimated from its residuals) and analyses the information: a parameter whose
95 % interval is wider than ±20 % or that ends at a bound is *not identifiable* from these
logs. Stage 2 holds those at the base rig's values and re-fits the others, so an
undetermined value never leaks into the identified rig. Hold-out logs are then predicted
with the identified rig: segment states fitted on the hold-out, parameters held.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ehakit.ident.fit import (
    FitState,
    Fitter,
    Problem,
    build_problem,
    fit_percent,
    initial_states,
    reweight,
    states_only,
)
from ehakit.ident.logs import Log
from ehakit.ident.space import IdentParam
from ehakit.ident.uncertainty import Uncertainty, analyse
from ehakit.params.rig import Rig


@dataclass
class ParamResult:
    """One parameter's outcome; ``value`` is what the identified rig uses."""

    name: str
    value: float
    estimate: float  # stage 1's estimate (shown, never used when not identifiable)
    base: float
    ci95: tuple[float, float]
    identifiable: bool
    unit: str
    reason: str


@dataclass
class Identification:
    """Everything ``identify`` found, for the files and the report."""

    params: list[ParamResult]
    rig: Rig
    uncertainty: Uncertainty
    fit: dict
    holdout: dict | None
    problem: Problem
    state: FitState
    holdout_problem: Problem | None = None
    holdout_state: FitState | None = None
    seconds: float = 0.0
    iterations: int = 0
    evaluations: int = 0
    notes: list[str] = field(default_factory=list)


def scores(prob: Problem, st: FitState) -> dict:
    """Angle RMSE [deg] and fit percent over all samples of the problem's logs."""
    y = prob.meas[:, 0]
    yhat = st.out[:, 0]
    return {
        "rmse_deg": float(np.degrees(np.sqrt(np.mean((y - yhat) ** 2)))),
        "fit_percent": fit_percent(y, yhat),
    }


def pressure_scores(prob: Problem, st: FitState) -> dict:
    """Fit percent of each measured pressure channel (report only)."""
    out = {}
    for c, name in ((1, "p1"), (2, "p2")):
        if prob.mask[:, c].any():
            out[name] = fit_percent(prob.meas[:, c], st.out[:, c])
    return out


def identify(
    logs: list[Log],
    base: Rig,
    params: list[IdentParam],
    holdout: list[Log] | None = None,
    segment_s: float = 0.2,
    load_mass: float | None = None,
    workers: int | None = None,
    progress=None,
) -> Identification:
    """Identify ``params`` of ``base`` from ``logs``; predict ``holdout`` with the result.

    ``load_mass`` [kg] is the hanging load during the logs (default: the base rig's).
    ``progress(text)`` is called between stages.
    """
    say = progress or (lambda _text: None)
    started = time.perf_counter()
    mass = base.plant.mass if load_mass is None else load_mass
    rig = base.with_overrides({"plant.mass": mass})
    prob = build_problem(logs, rig, params, segment_s, workers)
    ln0 = np.log([p.start(rig) for p in params])
    say(f"stage 1: {len(params)} parameters, {prob.n_segments} segments")
    fitter = Fitter(prob, progress=say)
    r1 = fitter.run(ln0, initial_states(prob, prob.plant_vector(ln0)))
    iterations, evaluations = r1.iterations, fitter.evaluations
    say(f"  {r1.iterations} iterations; re-weighting the channels by their residuals")
    prob.sigma = reweight(prob, r1.state)
    fitter = Fitter(prob, progress=say)
    r1 = fitter.run(r1.state.ln, r1.state.x0, max_iter=15, refine=3)
    iterations += r1.iterations
    evaluations += fitter.evaluations
    unc1 = analyse(fitter, r1)
    lo_b, hi_b = fitter.lo, fitter.hi
    ci1 = unc1.ci95(r1.state.ln, lo_b, hi_b)
    keep = [p for p, ok in zip(params, unc1.identifiable, strict=True) if ok]
    final_state, final_prob, unc_final, final_fitter = r1.state, prob, unc1, fitter
    estimates = dict(zip([p.name for p in params], np.exp(r1.state.ln), strict=True))
    if len(keep) < len(params):
        say(f"stage 2: {len(keep)} identifiable parameters, the others held at the base rig")
        prob2 = build_problem(logs, rig, keep, segment_s, workers)
        prob2.sigma = prob.sigma
        fitter2 = Fitter(prob2)
        ln_keep = np.log([estimates[p.name] for p in keep])
        x0 = r1.state.x0
        if keep:
            r2 = fitter2.run(ln_keep, x0, max_iter=15, refine=3)
            final_state, unc_final, final_fitter = r2.state, analyse(fitter2, r2), fitter2
            iterations += r2.iterations
            evaluations += fitter2.evaluations
        else:
            final_state = states_only(prob2, np.zeros(0), {})
            unc_final = None
        final_prob = prob2
    results = []
    overrides = {}
    final_names = [p.name for p in final_prob.params]
    if unc_final is not None:
        ci_final = unc_final.ci95(final_state.ln, final_fitter.lo, final_fitter.hi)
    for i, p in enumerate(params):
        base_value = float(getattr(rig.plant, p.name))
        if p.name in final_names and unc_final is not None:
            j = final_names.index(p.name)
            ok = bool(unc_final.identifiable[j])
            ci = ci_final[j]
            value = float(math.exp(final_state.ln[j]))
            reason = "determined by the log" if ok else _reason(unc_final, j)
        else:
            ok, ci, value = False, ci1[i], base_value
            reason = _reason(unc1, i)
        if ok:
            overrides[f"plant.{p.name}"] = value
        else:
            value = base_value
        results.append(
            ParamResult(
                name=p.name,
                value=value,
                estimate=float(estimates[p.name]),
                base=base_value,
                ci95=(float(ci[0]), float(ci[1])),
                identifiable=ok,
                unit=p.unit,
                reason=reason,
            )
        )
    # The twin runs at the logs' sample time, with the base rig's integration step.
    overrides["timing.sample_time"] = prob.sample_time
    overrides["timing.substeps"] = prob.substeps
    identified = rig.with_overrides(overrides)
    identified = dataclasses.replace(
        identified,
        name="identified",
        description=(
            f"identified by ehakit identify from {', '.join(log.source for log in logs)}; "
            f"base rig {base.name}; "
            + ", ".join(f"{r.name} {'fitted' if r.identifiable else 'kept'}" for r in results)
        ),
    )
    fit = scores(final_prob, final_state)
    held = None
    hold_prob = hold_state = None
    if holdout:
        say(f"hold-out: {len(holdout)} log(s)")
        hold_prob = build_problem(holdout, identified, [], segment_s, workers)
        hold_prob.sigma = prob.sigma
        hold_state = states_only(hold_prob, np.zeros(0), {})
        held = scores(hold_prob, hold_state)
    return Identification(
        params=results,
        rig=identified,
        uncertainty=unc1,
        fit=fit,
        holdout=held,
        problem=final_prob,
        state=final_state,
        holdout_problem=hold_prob,
        holdout_state=hold_state,
        seconds=time.perf_counter() - started,
        iterations=iterations,
        evaluations=evaluations,
    )


def _reason(unc: Uncertainty, i: int) -> str:
    if unc.at_bound[i]:
        return "ended at a bound of its search range"
    partners = [
        f"{unc.names[j]} ({unc.correlations[i, j]:+.2f})"
        for j in np.argsort(-np.abs(unc.correlations[i]))
        if j != i and abs(unc.correlations[i, j]) >= 0.9
    ]
    width = math.exp(1.959963984540054 * unc.sigma_ln[i])
    text = f"95 % interval spans ×/÷{width:.3g}"
    return text + (f"; correlated with {', '.join(partners)}" if partners else "")
