"""The stability constraint of ``ehakit tune``: analysis first, simulation second.

A candidate is rejected before any simulation if :mod:`ehakit.analysis` says it has no
margin, and after the simulations if any run diverges or the sampling-time margin run is
not bounded:

1. **Boundary-layer ESMO** (``ehakit.analysis.boundary_layer``). Inside the tanh layer the
   ESMO error system is linear with fast gain L = η/ε [1/s]. For the design model's slopes
   over the operating envelope (and for the reduced model, whose bound is L > 9ω/8), the
   candidate must be (a) stable with L divided by ``L_margin`` (so L is at least
   ``L_margin`` times the smallest stable gain), and (b) its discrete update (``substeps``
   Euler steps per sample) must stay stable up to ``ts_margin`` times the sampling time.
   Only ESMOBC tunes its observer; for the baselines the ESMO only monitors and this check
   is the same for every candidate.
2. **Linearised sampled loop** (``ehakit.analysis.sliding_point``), at ``ts_margin`` x Ts,
   at sliding points along the references (standstill and the peak reference rate, both
   signs, at each scenario's mid angle and load). Requiring a spectral radius below 1 at
   every point would reject the paper's own ESMOBC gains: on the Stribeck branch of the
   friction (0.03 to 0.5 rad/s) their radius exceeds 1 and the real loop settles on a
   small bounded limit cycle. The rule is therefore relative: **wherever the paper's gains
   of the same controller are linearly stable at ts_margin x Ts, the candidate must be
   too** (radius < 1). Points where the paper's slowest mode is barely stable, with a time
   constant Ts/(1 - radius) above ``linear_tau_max`` (10 s, half the 20 s evaluation
   window), are not used: there the verdict hangs on a mode too slow to matter (PID's
   paper gains sit at radius 0.99992, 19 s, at the fast sliding points). STW is not
   differentiable at zero error and skips this check.
3. **Simulation.** Every candidate is simulated on every scenario and plant variation at
   the nominal Ts (none may diverge), and once more at ``ts_margin`` x Ts on the
   ``margin_scenario`` with the nominal plant: that run must not diverge and its Me may be
   at most ``me_factor`` times the candidate's own mean Me at Ts (or the paper ESMOBC's,
   whichever is larger). A loop that sits on the pump limit is a relay, not a stable loop
   with margin: in every scenario (and in the margin run) the share of samples at the
   limit may exceed the paper ESMOBC's on the same runs by at most ``max_sat_frac``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ehakit.analysis import Envelope, continuous_poles, max_stable_sample_time, stable_L_interval
from ehakit.analysis.boundary_layer import REDUCED, Slopes, envelope_slopes
from ehakit.observers.esmo import ESMO
from ehakit.params.rig import ModelParams, Rig
from ehakit.scenario import Scenario


@dataclass(frozen=True)
class StabilityRules:
    """Margins a candidate must keep.

    Attributes
    ----------
    L_margin : float
        The ESMO fast gain L = η/ε must be at least this times the smallest stable L [-].
    ts_margin : float
        The ESMO update and the closed loop must stay stable/bounded at this times the
        rig's sampling time [-].
    margin_scenario : str
        Scenario of the closed-loop margin run (the fastest reference by default).
    me_factor : float
        In the margin run Me may grow to this times the nominal-Ts Me [-].
    max_sat_frac : float
        Largest share of an evaluation window at the pump limit beyond the paper ESMOBC's
        share on the same scenario [-].
    linear_loop : bool
        Apply rule 2 (the linearised loop, :class:`LoopRule`).
    linear_tau_max : float
        Rule 2 uses only points where the paper's slowest mode has a time constant below
        this [s].
    """

    L_margin: float = 1.25
    ts_margin: float = 1.5
    margin_scenario: str = "fast-light"
    me_factor: float = 3.0
    max_sat_frac: float = 0.01
    linear_loop: bool = True
    linear_tau_max: float = 10.0

    def __post_init__(self) -> None:
        if self.L_margin < 1 or self.ts_margin < 1:
            raise ValueError("stability margins must be >= 1")

    def to_dict(self) -> dict:
        """Plain-data form for reports."""
        return {
            "L_margin": self.L_margin,
            "ts_margin": self.ts_margin,
            "margin_scenario": self.margin_scenario,
            "me_factor": self.me_factor,
            "max_sat_frac": self.max_sat_frac,
            "linear_loop": self.linear_loop,
            "linear_tau_max": self.linear_tau_max,
        }


@dataclass(frozen=True)
class ObserverCheck:
    """Outcome of :func:`check_observer`.

    ``L`` [1/s] is η/ε; ``ts_max`` [s] the largest stable sampling time of the ESMO update
    over the slopes; ``violation`` >= 0 measures how far a rejected candidate is from the
    margins (0 if accepted), ``reason`` says why it was rejected ("" if accepted).
    """

    ok: bool
    L: float
    ts_max: float
    violation: float
    reason: str


def observer_slopes(
    model: ModelParams, scenarios: Sequence[Scenario], rig: Rig, n_speed: int = 41
) -> list[Slopes]:
    """Design-model slopes over the scenarios' envelope, plus the reduced model (zero
    slopes, the classic bound L > 9ω/8): the grid :func:`check_observer` tests."""
    env = Envelope.from_scenarios(list(scenarios), model, rig)
    return [REDUCED, *envelope_slopes(model, env, n_speed=n_speed, n_angle=3)]


def check_observer(
    observer: ESMO, slopes: Sequence[Slopes], ts: float, rules: StabilityRules
) -> ObserverCheck:
    """Check the boundary-layer ESMO of ``observer`` at sampling time ``ts`` [s]."""
    w, L, n = observer.omega, observer.eta / observer.eps, int(observer.substeps)
    low = L / rules.L_margin
    worst_re = -math.inf
    ts_max = math.inf
    for s in slopes:
        worst_re = max(worst_re, float(np.max(continuous_poles(w, low, s).real)))
        worst_re = max(worst_re, float(np.max(continuous_poles(w, L, s).real)))
        ts_max = min(ts_max, max_stable_sample_time(w, L, n, s))
    reasons = []
    violation = 0.0
    if worst_re >= 0:
        reasons.append(
            f"ESMO boundary layer unstable at L/{rules.L_margin:g} = {low:.4g} 1/s "
            f"(L = eta/eps = {L:.4g} 1/s, omega = {w:.4g} rad/s; reduced bound 9w/8 = "
            f"{9 * w / 8:.4g} 1/s)"
        )
        violation += 1.0 + worst_re / w
    need = rules.ts_margin * ts
    if ts_max < need:
        reasons.append(
            f"ESMO update unstable below {rules.ts_margin:g} Ts: largest stable Ts "
            f"{ts_max * 1e3:.4g} ms < {need * 1e3:.4g} ms"
        )
        violation += 1.0 + (need - ts_max) / need
    return ObserverCheck(not reasons, float(L), float(ts_max), float(violation), "; ".join(reasons))


def observer_summary(observer: ESMO, slopes: Sequence[Slopes], ts: float) -> dict:
    """Numbers for the report: L, the smallest stable L (worst slope, continuous) and the
    largest stable Ts of the ESMO update [1/s, 1/s, s]."""
    w, L, n = observer.omega, observer.eta / observer.eps, int(observer.substeps)
    lmins = [stable_L_interval(w, s)[0] for s in slopes]
    lmins = [x for x in lmins if math.isfinite(x)]
    return {
        "omega": w,
        "eta": observer.eta,
        "eps": observer.eps,
        "L": L,
        "L_min": max(lmins) if lmins else None,
        "L_min_reduced": 9.0 * w / 8.0,
        "ts_max": min(max_stable_sample_time(w, L, n, s) for s in slopes),
        "ts": ts,
    }


def sliding_points(scenarios: Sequence[Scenario]) -> list[tuple[float, float, float]]:
    """(angle [rad], rate [rad/s], load [kg]) along the references: standstill and the
    peak reference rate (both signs) at each scenario's mid angle, duplicates removed."""
    points: list[tuple[float, float, float]] = []
    for s in scenarios:
        r = s.reference
        mid = math.radians(r.offset_deg)
        rate = math.radians(r.amplitude_deg) * 2 * math.pi * r.frequency_hz
        for p in ((mid, 0.0, s.load_mass), (mid, rate, s.load_mass), (mid, -rate, s.load_mass)):
            if p not in points:
                points.append(p)
    return points


@dataclass(frozen=True)
class LoopCheck:
    """Outcome of :meth:`LoopRule.check`: ``radii`` at the checked points (None where the
    loop could not be linearised), ``violation`` >= 0 and ``reason`` ("" if accepted)."""

    ok: bool
    radii: tuple[float | None, ...]
    violation: float
    reason: str


class LoopRule:
    """Rule 2 of the module docstring for one controller family on one rig.

    ``reference`` is the paper's controller; the points where its loop radius at
    ``ts_margin`` x Ts is below 1 with a time constant Ts/(1 - radius) under
    ``linear_tau_max`` are the ones every candidate is checked at.
    """

    def __init__(self, reference, rig: Rig, scenarios: Sequence[Scenario], rules: StabilityRules):
        self.rig = rig
        self.sample_time = rig.timing.sample_time * rules.ts_margin
        self.ts_margin = rules.ts_margin
        self.applies = reference.name != "stw"
        self.all_points = sliding_points(scenarios)
        self.reference_radii = (
            self.radii(reference, self.all_points)
            if self.applies
            else [None] * len(self.all_points)
        )
        r_max = 1.0 - self.sample_time / rules.linear_tau_max
        self.points = [
            p
            for p, r in zip(self.all_points, self.reference_radii, strict=True)
            if r is not None and r < r_max
        ]

    def radii(self, controller, points) -> list[float | None]:
        """Loop radius at each point at ts_margin x Ts (None where linearisation fails)."""
        from ehakit.analysis import sliding_point

        out: list[float | None] = []
        for angle, rate, mass in points:
            try:
                op = sliding_point(
                    controller, self.rig, angle, rate, mass, sample_time=self.sample_time
                )
                out.append(float(op.linearize(split=False).loop_radius))
            except Exception:
                out.append(None)  # the analysis cannot say: left to the simulations
        return out

    def check(self, controller) -> LoopCheck:
        """Accept ``controller`` if its loop radius is < 1 at every checked point."""
        if not self.applies or not self.points:
            return LoopCheck(True, (), 0.0, "")
        radii = self.radii(controller, self.points)
        bad = [
            (p, r) for p, r in zip(self.points, radii, strict=True) if r is not None and r >= 1.0
        ]
        if not bad:
            return LoopCheck(True, tuple(radii), 0.0, "")
        (angle, rate, mass), worst = max(bad, key=lambda b: b[1])
        return LoopCheck(
            False,
            tuple(radii),
            float(worst - 1.0) * 100.0 + len(bad),
            f"linearised loop unstable at {self.ts_margin:g} Ts (radius {worst:.5f}) at "
            f"{math.degrees(angle):.1f} deg, {rate:+.3g} rad/s, {mass:g} kg, where the "
            f"paper's gains are stable ({len(bad)} of {len(self.points)} points)",
        )


def loop_radii(
    controller, rig: Rig, points: Sequence[tuple[float, float, float]]
) -> tuple[list[float | None], str]:
    """Spectral radius of the linearised sampled loop (``ehakit.analysis.sliding_point``)
    at each (angle [rad], rate [rad/s], load [kg]), and a note. None where the loop cannot
    be linearised (STW is not differentiable) or the analysis fails; the note then says
    why. Information only, see the module docstring."""
    from ehakit.analysis import sliding_point

    out: list[float | None] = []
    note = ""
    for angle, rate, mass in points:
        try:
            lin = sliding_point(controller, rig, angle, rate, mass).linearize(split=False)
            out.append(float(lin.loop_radius))
        except Exception as exc:
            out.append(None)
            note = note or f"{type(exc).__name__}: {str(exc).splitlines()[0][:200]}"
            if controller.name == "stw" or "numba" in type(exc).__module__:
                out += [None] * (len(points) - len(out))
                break
    return out, note


__all__ = [
    "LoopCheck",
    "LoopRule",
    "ObserverCheck",
    "StabilityRules",
    "check_observer",
    "loop_radii",
    "observer_slopes",
    "observer_summary",
    "sliding_points",
]
