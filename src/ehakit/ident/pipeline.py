"""``identify``: logs + base rig -> identified rig, intervals, fit, adequacy and hold-out.

1. **Global stage** (:mod:`ehakit.ident.search`): a scan of the declared ranges and a
   multi-start local search on a subset of the segments find the basin; a start from
   which the replay breaks is a bad start, never an error (only all starts breaking is).
2. **Stage 1** fits every requested parameter on the whole log (then once more with the
   channel weights re-estimated from its residuals) and analyses the information: a
   parameter whose 95 % interval (the wider of noise-only and robust) is wider than
   ±20 % or that ends at a bound is *not identifiable* from these logs.
3. **Stage 2** holds those at the base rig's values and re-fits the others, so an
   undetermined value never reaches the identified rig, whatever the optimiser reached.
4. The **adequacy check** (:mod:`ehakit.ident.adequacy`) and the hold-out logs (segment
   states fitted on the hold-out, parameters held) say whether the model explains the
   logs at all.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass, field

import numpy as np

from ehakit.ident import adequacy as adequacy_check
from ehakit.ident.fit import (
    BadStart,
    FitState,
    Fitter,
    Problem,
    build_problem,
    fit_percent,
    initial_states,
    reweight,
    states_only,
)
from ehakit.ident.logs import Log, LogError, check_excitation, check_plausible
from ehakit.ident.search import global_start
from ehakit.ident.space import CATALOGUE, LOG, IdentParam
from ehakit.ident.uncertainty import LN_TOL, Z95, Uncertainty, analyse
from ehakit.params.rig import Rig

# Effects between command and pump the model most often lacks: the adequacy check frees
# each one not fitted and tests whether the log shows it (ehakit.ident.adequacy).
ALTERNATIVES = ("motor_time_constant", "actuation_delay")


class IdentError(LogError):
    """The logs cannot be identified with this rig's model; the message says why."""


@dataclass
class ParamResult:
    """One parameter's outcome; ``value`` is what the identified rig uses."""

    name: str
    value: float
    estimate: float  # stage 1's estimate (shown, never used when not identifiable)
    base: float
    ci95: tuple[float, float]  # noise-only
    ci95_robust: tuple[float, float]  # sandwich (see ehakit.ident.uncertainty)
    identifiable: bool
    unit: str
    reason: str
    where: str = "plant"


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
    adequacy: adequacy_check.Adequacy
    combinations: list[dict] = field(default_factory=list)
    holdout_problem: Problem | None = None
    holdout_state: FitState | None = None
    seconds: float = 0.0
    iterations: int = 0
    evaluations: int = 0
    notes: list[str] = field(default_factory=list)

    @property
    def trustworthy(self) -> bool:
        """The model explains the logs and at least one parameter was determined."""
        return self.adequacy.adequate and any(r.identifiable for r in self.params)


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


def _local_fit(prob: Problem, ln_start: np.ndarray, say, fallback: np.ndarray | None = None):
    """Levenberg-Marquardt on the whole problem from ``ln_start`` (then ``fallback`` if
    the replay breaks from the first); :class:`IdentError` if both break."""
    for ln in (ln_start, fallback):
        if ln is None:
            continue
        fitter = Fitter(prob, progress=say)
        try:
            return fitter, fitter.run(ln, initial_states(prob, ln[None])[0])
        except BadStart as exc:
            say(f"  bad start ({exc}); trying the next")
    raise IdentError(
        f"{', '.join(log.source for log in prob.logs)}: the replay of the log breaks from "
        "every start (the plant's model cannot follow this log: check the units, the "
        "load mass and the base rig)"
    )


def structural_alternatives(
    logs: list[Log],
    rig: Rig,
    prob: Problem,
    st: FitState,
    requested: set[str],
    segment_s: float,
    workers,
    say,
) -> list[dict]:
    """The fit ``st`` of ``prob`` repeated with each of :data:`ALTERNATIVES` (not among
    the ``requested`` parameters: those were judged already) freed, from ``st``: its value,
    the drop of χ² (2 × cost, the same channel weights) and, where the drop passes the
    likelihood-ratio test, the other parameters' estimates and robust σ under that model."""
    fitted = {p.name for p in prob.params}
    tried = []
    for name in ALTERNATIVES:
        if name in fitted or name in requested or not prob.params:
            continue
        ext = build_problem(logs, rig, [*prob.params, CATALOGUE[name]], segment_s, workers)
        ext.sigma = prob.sigma
        alt = ext.params[-1]
        ln0 = np.append(st.ln, math.log(alt.start(rig, ext.delay_default)))
        fitter = Fitter(ext)
        try:
            r = fitter.run(ln0, st.x0, max_iter=10, refine=2)
        except BadStart:
            continue
        drop = 2.0 * (st.seg_cost - r.state.seg_cost)
        at_bound = min(r.state.ln[-1] - fitter.lo[-1], fitter.hi[-1] - r.state.ln[-1]) < 1e-3
        entry = {
            "name": name,
            "value": float(math.exp(r.state.ln[-1])),
            "unit": alt.unit,
            # At a bound the freed effect is absent (a lag of 0.2 ms, a delay of 1 µs): the
            # model is the null one, and any change of χ² is the segment states settling.
            "chi2_drop": 0.0 if at_bound else float(np.sum(drop)),
            "segments_better": float(np.mean(drop > 0)),
        }
        if adequacy_check.explains(entry):
            unc = analyse(fitter, r)
            entry["ln"] = r.state.ln[:-1]
            entry["sigma"] = unc.sigma_used[:-1]
        say(
            f"  with {name} freed: {entry['value']:.3g} {alt.unit}, χ² lower by "
            f"{np.sum(drop):.4g}, {entry['segments_better']:.0%} of the segments fit better"
        )
        tried.append(entry)
    return tried


def identify(
    logs: list[Log],
    base: Rig,
    params: list[IdentParam],
    holdout: list[Log] | None = None,
    segment_s: float = 0.2,
    load_mass: float | None = None,
    workers: int | None = None,
    progress=None,
    search: bool = True,
) -> Identification:
    """Identify ``params`` of ``base`` from ``logs``; predict ``holdout`` with the result.

    ``load_mass`` [kg] is the hanging load during the logs (default: the base rig's).
    ``search`` runs the global stage first (off: start the local search at the base rig).
    ``progress(text)`` is called between stages. Raises :class:`LogError` for a log that
    cannot inform any parameter (see :func:`ehakit.ident.logs.check_excitation`) and
    :class:`IdentError` when the replay breaks from every start.
    """
    say = progress or (lambda _text: None)
    started = time.perf_counter()
    mass = base.plant.mass if load_mass is None else load_mass
    rig = base.with_overrides({"plant.mass": mass})
    for log in [*logs, *(holdout or [])]:
        check_plausible(log, rig)
        check_excitation(log, rig)
    prob = build_problem(logs, rig, params, segment_s, workers)
    params = prob.params
    ln0 = np.log([p.start(rig, prob.delay_default) for p in params])
    ln_start = ln0
    if search and params:
        try:
            ln_start, _ = global_start(prob, ln0, progress=say)
        except BadStart as exc:
            raise IdentError(f"{', '.join(log.source for log in logs)}: {exc}") from None
    say(f"stage 1: {len(params)} parameters, {prob.n_segments} segments")
    fitter, r1 = _local_fit(prob, ln_start, say, fallback=ln0 if search else None)
    iterations, evaluations = r1.iterations, fitter.evaluations
    say(f"  {r1.iterations} iterations; re-weighting the channels by their residuals")
    prob.sigma = reweight(prob, r1.state)
    fitter = Fitter(prob, progress=say)
    r1 = fitter.run(r1.state.ln, r1.state.x0, max_iter=15, refine=3)
    converged = r1.converged  # every fit the values and the held set come from
    iterations += r1.iterations
    evaluations += fitter.evaluations
    unc1 = analyse(fitter, r1)
    estimates = dict(zip([p.name for p in params], np.exp(r1.state.ln), strict=True))
    final_state, final_prob, unc_final, final_fitter = r1.state, prob, unc1, fitter
    # Stage 2, in rounds: hold first what ended at a bound (an effect the log shows absent:
    # no lag, no deadband), then what stays undetermined; re-fit the rest each time (a
    # parameter correlated only with a held one can become determined).
    held: dict[str, tuple[str, np.ndarray, np.ndarray]] = {}  # name: reason, ci, robust ci
    current = list(params)
    tested: set[str] = set()
    while unc_final is not None:
        names = [p.name for p in current]
        lo_b, hi_b, ln_b = final_fitter.lo, final_fitter.hi, final_state.ln
        ci = unc_final.ci95(ln_b, lo_b, hi_b)
        ci_rob = unc_final.ci95(ln_b, lo_b, hi_b, robust=True)
        refit = None
        bound = {n for n, b in zip(names, unc_final.at_bound, strict=True) if b}
        # An effect whose absence is a value (no lag, no deadband, no extra delay) counts
        # only if the log needs it: without it, the fit must be worse by the adequacy
        # check's likelihood-ratio test (a lag and a delay of a few tenths of a millisecond
        # explain the same log, and a local interval cannot say so). Tested before the
        # undetermined are held (a lag can look undetermined only beside a free delay),
        # in the catalogue's order.
        optional = [
            p for p in sorted(current, key=lambda q: list(CATALOGUE).index(q.name))
            if p.effect and p.name not in tested
        ]  # fmt: skip
        if bound:
            drop = bound
            reasons = {n: _reason(unc_final, i) for i, n in enumerate(names) if n in drop}
        elif optional:
            p = optional[0]
            tested.add(p.name)
            refit = _refit(logs, rig, [q for q in current if q is not p], prob.sigma,
                           estimates, final_state, segment_s, workers)  # fmt: skip
            if refit is None:
                continue
            worse = 2.0 * (refit[1].state.seg_cost - final_state.seg_cost)
            test = {"chi2_drop": float(np.sum(worse)), "segments_better": float(np.mean(worse > 0))}
            say(f"  without {p.name}: χ² higher by {test['chi2_drop']:.4g}")
            if adequacy_check.explains(test):
                continue
            drop = {p.name}
            reasons = {
                p.name: f"not needed: the log is explained as well with the base value "
                f"{p.base(rig, prob.delay_default):.4g} {p.unit} (χ² {test['chi2_drop']:+.3g} "
                "without it)"
            }
        elif not all(unc_final.identifiable):
            drop = {n for n, ok in zip(names, unc_final.identifiable, strict=True) if not ok}
            reasons = {n: _reason(unc_final, i) for i, n in enumerate(names) if n in drop}
        else:
            break
        for i, n in enumerate(names):
            if n in drop:
                held[n] = (reasons[n], ci[i], ci_rob[i])
        current = [p for p in current if p.name not in drop]
        say(f"stage 2: {', '.join(sorted(drop))} held at the base rig; {len(current)} left")
        if not current:
            final_prob = build_problem(logs, rig, [], segment_s, workers)
            final_prob.sigma = prob.sigma
            final_state, unc_final = states_only(final_prob, np.zeros(0), {}), None
            break
        if refit is None:
            refit = _refit(logs, rig, current, prob.sigma, estimates, final_state, segment_s,
                           workers)  # fmt: skip
            if refit is None:
                raise IdentError(
                    f"{', '.join(log.source for log in logs)}: with the undetermined "
                    "parameters at the base rig's values the replay breaks from every start"
                )
        final_fitter, r2 = refit
        converged = converged and r2.converged
        final_prob, final_state, unc_final = final_fitter.prob, r2.state, analyse(*refit)
        estimates.update(zip([p.name for p in current], np.exp(r2.state.ln), strict=True))
        iterations += r2.iterations
        evaluations += final_fitter.evaluations
    results = []
    overrides = {}
    final_names = [p.name for p in final_prob.params]
    say("model check: freeing what the model may lack")
    alternatives = structural_alternatives(
        logs, rig, final_prob, final_state, {p.name for p in params}, segment_s, workers, say
    )
    if unc_final is not None:
        ci_final = unc_final.ci95(final_state.ln, final_fitter.lo, final_fitter.hi)
        ci_final_rob = unc_final.ci95(final_state.ln, final_fitter.lo, final_fitter.hi, True)
        for alt in alternatives:  # robust intervals also hold the fits that explain more
            if "ln" in alt:
                half = Z95 * alt["sigma"]
                lo = np.exp(np.maximum(alt["ln"] - half, final_fitter.lo))
                hi = np.exp(np.minimum(alt["ln"] + half, final_fitter.hi))
                ci_final_rob = np.column_stack(
                    [np.minimum(ci_final_rob[:, 0], lo), np.maximum(ci_final_rob[:, 1], hi)]
                )
    for p in params:
        base_value = p.base(rig, prob.delay_default)
        if p.name in final_names and unc_final is not None:
            j = final_names.index(p.name)
            ok = bool(unc_final.identifiable[j])
            ci, ci_rob = ci_final[j], ci_final_rob[j]
            value = float(math.exp(final_state.ln[j]))
            reason = "determined by the log" if ok else _reason(unc_final, j)
            if ok and math.log(ci_rob[1] / ci_rob[0]) / 2 > LN_TOL:
                ok = False
                reason = (
                    "its robust interval, which holds the fits with the effects the log "
                    f"shows freed, spans ×/÷{math.sqrt(ci_rob[1] / ci_rob[0]):.3g}"
                )
        else:
            ok = False
            reason, ci, ci_rob = held[p.name]
        if ok and p.where != LOG:
            overrides[f"plant.{p.name}"] = value
        if not ok:
            value = base_value
        results.append(
            ParamResult(
                name=p.name,
                value=value,
                estimate=float(estimates[p.name]),  # the last fit's that freed it
                base=base_value,
                ci95=(float(ci[0]), float(ci[1])),
                ci95_robust=(float(ci_rob[0]), float(ci_rob[1])),
                identifiable=ok,
                unit=p.unit,
                reason=reason,
                where=p.where,
            )
        )
    undetermined = [r.name for r in results if not r.identifiable]
    combos = unc1.combinations(undetermined)
    bases = {r.name: _positive(r, prob) for r in results}
    for c in combos:
        c["value"] = math.exp(sum(w * math.log(estimates[n]) for n, w in c["weights"].items()))
        c["base"] = math.exp(sum(w * math.log(bases[n]) for n, w in c["weights"].items()))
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
            + ", ".join(
                f"{r.name} {'fitted' if r.identifiable else 'kept'}"
                for r in results
                if r.where != LOG
            )
        ),
    )
    fit = scores(final_prob, final_state)
    held = None
    hold_prob = hold_state = None
    if holdout:
        say(f"hold-out: {len(holdout)} log(s)")
        delay = {r.name: r.value for r in results if r.where == LOG and r.identifiable}
        hold_prob = build_problem(holdout, identified, [], segment_s, workers)
        hold_prob.sigma = prob.sigma
        hold_state = states_only(hold_prob, np.zeros(0), delay)
        held = scores(hold_prob, hold_state)
    check = adequacy_check.check(
        final_prob,
        final_state,
        prob.noise,
        (hold_prob, hold_state) if hold_prob is not None else None,
        [{k: v for k, v in a.items() if k not in ("ln", "sigma")} for a in alternatives],
    )
    if not converged and final_prob.params:
        # Residuals of a search cut short are not a model's: no interval holds then.
        check.adequate = False
        check.findings.insert(
            0,
            "the search stopped at its iteration limit before converging (the values, "
            "and which parameters count as determined, do not come from a minimum of the "
            "fit: start from a base rig closer to yours, --base, or fit fewer parameters)",
        )
    if not check.adequate:
        say("warning: " + check.message())
    return Identification(
        params=results,
        rig=identified,
        uncertainty=unc1,
        fit=fit,
        holdout=held,
        problem=final_prob,
        state=final_state,
        adequacy=check,
        combinations=combos,
        holdout_problem=hold_prob,
        holdout_state=hold_state,
        seconds=time.perf_counter() - started,
        iterations=iterations,
        evaluations=evaluations,
    )


def _refit(logs, rig, params, sigma, estimates, st, segment_s, workers):
    """(fitter, result) of ``params`` from their latest ``estimates`` and the segment
    states of ``st`` (the others at the base rig's values); None if the replay breaks."""
    prob = build_problem(logs, rig, params, segment_s, workers)
    prob.sigma = sigma
    fitter = Fitter(prob)
    try:
        r = fitter.run(np.log([estimates[p.name] for p in params]), st.x0, max_iter=15, refine=3)
    except BadStart:
        return None
    return fitter, r


def _positive(r: ParamResult, prob: Problem) -> float:
    """A parameter's base value for a log-scale combination (a zero: its search start)."""
    if r.base > 0:
        return r.base
    p = next(p for p in prob.params if p.name == r.name)
    return p.start_if_zero


def _reason(unc: Uncertainty, i: int) -> str:
    if unc.at_bound[i]:
        return "ended at a bound of its search range"
    partners = [
        f"{unc.names[j]} ({unc.correlations[i, j]:+.2f})"
        for j in np.argsort(-np.abs(unc.correlations[i]))
        if j != i and abs(unc.correlations[i, j]) >= 0.9
    ]
    width = math.exp(Z95 * float(unc.sigma_used[i]))
    text = f"95 % interval spans ×/÷{width:.3g} (at most ×/÷{math.exp(LN_TOL):.2g})"
    return text + (f"; correlated with {', '.join(partners)}" if partners else "")
