"""``ehakit analyze`` as a library call: every number of the analysis in one object.

:func:`analyze` runs Theorem 1, the boundary-layer observer and the linearised closed loop
for one controller on one rig; :class:`AnalysisReport` prints itself as Markdown, writes
JSON, and hands its linearisations to python-control.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ehakit import jsonio
from ehakit.analysis.boundary_layer import BoundaryLayerReport, boundary_layer_report
from ehakit.analysis.envelope import DisturbanceBounds, Envelope, disturbance_bounds
from ehakit.analysis.linearize import Linearization, Margins, margins
from ehakit.analysis.operating import (
    OperatingPoint,
    SampleTimeSweep,
    SpeedScan,
    reference_points,
    sample_time_sweep,
    sliding_point,
    speed_scan,
)
from ehakit.analysis.theorem1 import (
    Lipschitz,
    Theorem1,
    lipschitz_constants,
    omega_threshold_optimal_q,
    optimal_q_scale,
    theorem1_bounds,
)
from ehakit.analysis.theorem2 import Theorem2Rate, theorem2_rate
from ehakit.control.base import Controller
from ehakit.observers.esmo import ESMO
from ehakit.params.rig import Rig
from ehakit.render import Document, Table
from ehakit.scenario import Scenario, load_scenario, scenario_names
from ehakit.sim.run import resolve

OMEGA_GRID = np.geomspace(10.0, 1e9, 321)


@dataclass(frozen=True)
class PointResult:
    """One sliding point along a scenario's reference: where, and what the loop does there.

    ``t`` [s] on the reference, ``angle`` [rad], ``rate`` [rad/s]; ``radius`` and
    ``loop_radius`` (see :class:`~ehakit.analysis.linearize.Linearization`); ``dominant``
    the largest-modulus eigenvalues; ``margins`` (None if the controller is not
    differentiable); ``residual`` of the Newton solve.
    """

    scenario: str
    t: float
    angle: float
    rate: float
    load_mass: float
    radius: float
    loop_radius: float
    dominant: np.ndarray
    margins: Margins | None
    residual: float
    linearization: Linearization = field(repr=False)


@dataclass(frozen=True)
class AnalysisReport:
    """Everything :func:`analyze` measured (see docs/analysis.md for what each means)."""

    controller: Controller
    rig: Rig
    sample_time: float
    envelope: Envelope
    lipschitz: Lipschitz
    disturbances: DisturbanceBounds
    theorem1: Theorem1
    theorem1_opt_threshold: float
    boundary_layer: BoundaryLayerReport
    points: list[PointResult]
    sweeps: list[SampleTimeSweep]
    speed_scans: list[SpeedScan]
    notes: list[str]

    # ----- summaries ---------------------------------------------------------------------
    def theorem2(self) -> Theorem2Rate | None:
        """Theorem 2's rate Γc at the controller's ω (None for the baselines)."""
        c = self.controller
        if c.name != "esmobc":
            return None
        g = self.theorem1_at(c.observer.omega)["Gamma"]
        return theorem2_rate(c.k1, c.k2, c.k3, c.T1, c.T2, g)

    def theorem1_at(self, omega: float) -> dict[str, float]:
        """Γ, Π and the bounds at one ω [rad/s] (Q as analysed, and Q scaled optimally)."""
        th = theorem1_bounds(np.array([omega]), self.lipschitz, self.disturbances, self.theorem1.Q)
        s = optimal_q_scale(omega, self.lipschitz, self.theorem1.Q)
        opt = theorem1_bounds(
            np.array([omega]), self.lipschitz, self.disturbances, s * self.theorem1.Q
        )
        return {
            "omega": omega,
            "Gamma": float(th.Gamma[0]),
            "Pi": float(th.Pi[0]),
            "bound_V": float(th.bound_V[0]),
            "q_scale_opt": s,
            "Gamma_opt": float(opt.Gamma[0]),
            "bound_eps_opt": float(opt.bound_eps[0]),
        }

    def worst_point(self) -> PointResult | None:
        """The point with the largest loop radius."""
        return max(self.points, key=lambda p: p.loop_radius) if self.points else None

    def to_dict(self) -> dict:
        """Plain data (JSON-safe: inf/nan as strings)."""
        th = self.theorem1
        bl = self.boundary_layer
        w = self.controller.observer.omega
        return _clean(
            {
                "controller": self.controller.to_dict(),
                "rig": self.rig.name,
                "sample_time_s": self.sample_time,
                "envelope": {
                    "theta_rad": self.envelope.theta,
                    "omega_rad_s": self.envelope.omega,
                    "x3_rad_s2": self.envelope.x3,
                    "source": self.envelope.source,
                },
                "lipschitz": {
                    "C1_per_s": self.lipschitz.C1,
                    "C2_per_s2": self.lipschitz.C2,
                    "C3_per_s": self.lipschitz.C3,
                    "C_x1_per_s3": self.lipschitz.C_x1,
                    "f1_slope_range_per_s": self.lipschitz.f1_slope_range,
                },
                "disturbances": {
                    "delta1_rad_s2": self.disturbances.delta1,
                    "gamma2_rad_s4": self.disturbances.gamma2,
                    "gamma2_p99_rad_s4": self.disturbances.gamma2_p99,
                    "window": self.disturbances.window,
                    "per_scenario": [
                        {"scenario": n, "max_d1": a, "max_h2": b, "p99_h2": c}
                        for n, a, b, c in self.disturbances.per_scenario
                    ],
                },
                "theorem1": {
                    "A": _A().tolist(),
                    "A_eigenvalues": np.linalg.eigvals(_A()).real.tolist(),
                    "Q": th.Q.tolist(),
                    "P": th.P.tolist(),
                    "P_eigenvalues": np.linalg.eigvalsh(th.P).tolist(),
                    "lambda1_2_3": th.lambdas,
                    "omega_Gamma_positive": th.omega_positive,
                    "omega_Gamma_positive_best_scalar_Q": self.theorem1_opt_threshold,
                    "at_controller_omega": self.theorem1_at(w),
                    "theorem2_rate": None if self.theorem2() is None else vars(self.theorem2()),
                },
                "boundary_layer": {
                    "L_per_s": bl.L,
                    "poles_reduced": _cplx(bl.poles_reduced),
                    "zpoles_reduced": _cplx(bl.zpoles_reduced),
                    "poles_at_rest": _cplx(bl.poles_rest),
                    "zpoles_at_rest": _cplx(bl.zpoles_rest),
                    "L_min_reduced": bl.L_min_reduced,
                    "L_min_worst": bl.L_min_worst,
                    "L_min_worst_at_speed": bl.worst_L_at.x2,
                    "L_interval_discrete_reduced": bl.L_interval_discrete_reduced,
                    "L_interval_discrete_worst": bl.L_interval_discrete_worst,
                    "ts_max_reduced_s": bl.ts_max_reduced,
                    "ts_max_worst_s": bl.ts_max_worst,
                    "ts_max_worst_at_speed": bl.worst_ts_at.x2,
                    "linear_layer_width_rad": bl.layer_width,
                },
                "points": [
                    {
                        "scenario": p.scenario,
                        "t_s": p.t,
                        "angle_rad": p.angle,
                        "rate_rad_s": p.rate,
                        "radius": p.radius,
                        "loop_radius": p.loop_radius,
                        "dominant": _cplx(p.dominant),
                        "margins": None if p.margins is None else vars(p.margins),
                        "residual": p.residual,
                    }
                    for p in self.points
                ],
                "sweeps": [
                    {
                        "angle_rad": s.angle,
                        "rate_rad_s": s.rate,
                        "load_mass_kg": s.load_mass,
                        "ts_max_s": s.ts_max,
                        "ts_max_loop_s": s.ts_max_loop,
                        "ts_s": s.ts.tolist(),
                        "radius": s.radius.tolist(),
                        "loop_radius": s.loop_radius.tolist(),
                        "observer_substeps": s.observer_substeps,
                        "plant_step_s": s.plant_step,
                    }
                    for s in self.sweeps
                ],
                "speed_scans": [
                    {
                        "angle_rad": sc.angle,
                        "load_mass_kg": sc.load_mass,
                        "rate_rad_s": sc.rate.tolist(),
                        "loop_radius": sc.loop_radius.tolist(),
                        "unstable_rad_s": sc.unstable,
                    }
                    for sc in self.speed_scans
                ],
                "notes": self.notes,
            }
        )

    def write_json(self, path: str | Path) -> None:
        """Write :meth:`to_dict` as JSON."""
        jsonio.write_json(path, self.to_dict(), indent=1)

    def document(self) -> Document:
        """The report as a :class:`~ehakit.render.Document` (what it says; the render layer
        formats it as Markdown or HTML)."""
        c = self.controller
        o = c.observer
        th = self.theorem1
        bl = self.boundary_layer
        lip = self.lipschitz
        d = self.disturbances
        at = self.theorem1_at(o.omega)
        doc = Document(f"ehakit analyze: {c.name} on {self.rig.name}, Ts = {_ms(self.sample_time)}")
        doc.heading("Theorem 1 (ESMO in sliding mode)")
        theorem = [
            f"envelope: {self.envelope.describe()} ({self.envelope.source})",
            f"Lipschitz: C1 = {lip.C1:.6g} 1/s (|f1'| peak at {lip.C1_at:.2g} rad/s; "
            f"f1' spans {lip.f1_slope_range[0]:.5g} .. {lip.f1_slope_range[1]:.5g} 1/s), "
            f"C2 = {lip.C2:.6g} 1/s², C3 = {lip.C3:.6g} 1/s (C_x1 = {lip.C_x1:.4g} 1/s³, unused)",
            f"measured from simulation ({d.window} windows): δ1 = max|d1| = {d.delta1:.4g} "
            f"rad/s², γ2 = max|h2| = {d.gamma2:.4g} rad/s⁴ (99th percentile {d.gamma2_p99:.3g})",
            f"A eigenvalues: {_fmt_c(np.linalg.eigvals(_A()))} (characteristic (s+1)³)",
            f"Q = {_fmt_mat(th.Q)}, P = {_fmt_mat(th.P)}, "
            f"eig(P) = {_fmt_r(np.linalg.eigvalsh(th.P))}",
            f"λ1 = ‖PB‖² = {th.lambdas[0]:.4g}, λ2 = ‖PC‖² = {th.lambdas[1]:.4g}, "
            f"λ3 = ‖PD‖² = {th.lambdas[2]:.4g}",
            f"Γ_ESMO > 0 for ω in {_fmt_intervals(th.omega_positive)} rad/s "
            f"(best scalar Q: ω > {self.theorem1_opt_threshold:.4g} rad/s)",
            f"at ω = {o.omega:g} rad/s: Γ = {at['Gamma']:.4g} 1/s, Π = {at['Pi']:.4g} "
            f"(rad/s)²/s; with the best scalar Q ({at['q_scale_opt']:.3g} I): "
            f"Γ = {at['Gamma_opt']:.4g} 1/s"
            + ("" if at["Gamma"] > 0 else " — the theorem gives no bound here"),
        ]
        t2 = self.theorem2()
        if t2 is not None:
            theorem.append(
                f"Theorem 2: Γc = min(2 min(k - ½) = {t2.gain_term:.4g}, 2 min(1/T - 1) = "
                f"{t2.filter_term:.4g}, Γ_ESMO = {t2.esmo_term:.4g}) = {t2.rate:.4g} 1/s, "
                f"set by the {t2.limited_by}"
            )
        doc.bullets(theorem)
        doc.heading("Boundary-layer observer (tanh ESMO, linear inside the layer)")
        doc.bullets([
            f"L = η/ε = {o.eta:g}/{o.eps:g} = {bl.L:.5g} 1/s, ω = {o.omega:g} rad/s, "
            f"{o.substeps:g} Euler substeps per sample",
            f"reduced model s⁴ + L(s+ω)³: poles {_fmt_c(bl.poles_reduced)} 1/s; "
            f"discrete {_fmt_c(bl.zpoles_reduced)}",
            f"at standstill (f1' = {bl.rest.a1:.5g} 1/s): poles {_fmt_c(bl.poles_rest)} 1/s; "
            f"discrete {_fmt_c(bl.zpoles_rest)}",
            f"smallest stable L: {bl.L_min_reduced:.5g} 1/s reduced (9ω/8), "
            f"{bl.L_min_worst:.5g} 1/s worst over the envelope (at {bl.worst_L_at.x2:.3g} rad/s, "
            f"f1' = {bl.worst_L_at.a1:.4g} 1/s)",
            "stable L of the discrete update at Ts: "
            f"{_fmt_interval(bl.L_interval_discrete_reduced)} reduced, "
            f"{_fmt_interval(bl.L_interval_discrete_worst)} worst case",
            f"largest stable Ts at this L: {_ms(bl.ts_max_reduced)} reduced, "
            f"{_ms(bl.ts_max_worst)} worst (at {bl.worst_ts_at.x2:.3g} rad/s, "
            f"f1' = {bl.worst_ts_at.a1:.5g} 1/s)",
            f"linear part of the layer: |x~1| < {bl.layer_width * 1e3:.3g} mrad "
            f"(local gain L sech² stays above the worst-case L_min)",
        ])  # fmt: skip
        doc.heading("Closed loop linearised at sliding points along the references")
        points = Table(["scenario", "t [s]", "angle [deg]", "rate [rad/s]", "radius",
                        "loop radius", "GM", "GM low", "PM [deg]", "w_gc [rad/s]",
                        "min|1+L|"])  # fmt: skip
        for p in self.points:
            m = p.margins
            mm = (
                ["-"] * 5
                if m is None
                else [
                    _g(m.gain_margin),
                    _g(m.gain_margin_low),
                    f"{m.phase_margin:.3g}",
                    f"{m.w_gain:.4g}",
                    f"{m.stability_margin:.3g}",
                ]
            )
            points.add(p.scenario, f"{p.t:.2f}", f"{math.degrees(p.angle):.2f}",
                       f"{p.rate:+.4f}", f"{p.radius:.6f}", f"{p.loop_radius:.6f}",
                       *mm)  # fmt: skip
        doc.table(points)
        crossings = [
            f"{p.scenario} t = {p.t:.2f} s: negative real axis at "
            + (", ".join(f"{w:.4g} rad/s (GM {g:.4g})" for w, g in p.margins.phase_crossings)
               or "none")
            + "; |L| = 1 at "
            + (", ".join(f"{w:.4g} rad/s (PM {q:.3g} deg)" for w, q in p.margins.gain_crossings)
               or "none")
            for p in self.points
            if p.margins is not None
        ]  # fmt: skip
        if crossings:
            doc.paragraph("Every crossing of the Nyquist curve (python-control, "
                          "docs/reliability.md):").bullets(crossings)  # fmt: skip
        doc.paragraph(
            "Margins are those of the loop broken at the plant input and mean something only "
            "where the loop radius is below 1."
        )
        doc.bullets([
            f"steady sliding at {math.degrees(scan.angle):.1f}°, {scan.load_mass:g} kg: "
            "unstable for speeds "
            + (", ".join(f"{a:+.3g}..{b:+.3g}" for a, b in scan.unstable) or "(none)")
            + f" rad/s (of {scan.rate.min():+.3g}..{scan.rate.max():+.3g} scanned)"
            for scan in self.speed_scans
        ])  # fmt: skip
        doc.heading("Largest stable sampling time (Ts swept, point re-solved at each Ts)")
        sweeps = Table(["angle [deg]", "rate [rad/s]", "load [kg]", "Ts_max (all)",
                        "Ts_max (loop)"])  # fmt: skip
        for s in self.sweeps:
            sweeps.add(f"{math.degrees(s.angle):.1f}", f"{s.rate:+.4f}", f"{s.load_mass:g}",
                       _ms_bound(s.ts_max, s.ts), _ms_bound(s.ts_max_loop, s.ts))  # fmt: skip
        doc.table(sweeps)
        if self.notes:
            doc.heading("Notes").bullets(self.notes)
        return doc

    def to_markdown(self) -> str:
        """A readable summary with units (``report.md``)."""
        return self.document().to_markdown()

    def to_html(self) -> str:
        """The same summary as one self-contained HTML page."""
        return self.document().to_html()


def analyze(
    controller: Controller,
    rig: Rig,
    scenarios: list[Scenario] | None = None,
    n_points: int = 8,
    sweep: bool = True,
    scan: bool = True,
    Q: np.ndarray | None = None,
    omega_grid: np.ndarray | None = None,
) -> AnalysisReport:
    """Analyse ``controller`` on ``rig`` over ``scenarios`` (default: the shipped three).

    ``n_points`` sliding points per scenario; ``sweep`` runs the sampling-time sweeps at
    standstill (per load) and at the fastest point of each scenario; ``scan`` the
    stability of steady sliding against the speed (mid-envelope angle, per load); ``Q`` is
    Theorem 1's weight (default I), ``omega_grid`` [rad/s] its ω grid.
    """
    scens = scenarios or [load_scenario(n) for n in scenario_names()]
    ctrl = resolve(controller, rig)
    o = ctrl.observer
    if not isinstance(o, ESMO):  # Theorem 1 and the boundary layer are the ESMO's: say so first
        runs = "runs without an observer" if o is None else f"runs the {o.name!r} observer"
        raise ValueError(
            f"ehakit analyze is built on the ESMO (Theorem 1, the boundary-layer observer): "
            f"controller {ctrl.name!r} {runs}; analyze a controller that runs the ESMO"
        )
    env = Envelope.from_scenarios(scens, ctrl.model, rig)
    lip = lipschitz_constants(ctrl.model, env)
    dist = disturbance_bounds(ctrl, rig, scens)
    th = theorem1_bounds(OMEGA_GRID if omega_grid is None else omega_grid, lip, dist, Q)
    ts = rig.timing.sample_time
    bl = boundary_layer_report(o.omega, o.eta, o.eps, ts, int(o.substeps), ctrl.model, env)
    notes: list[str] = []
    points: list[PointResult] = []
    sweeps: list[SampleTimeSweep] = []
    scans: list[SpeedScan] = []
    if not type(ctrl).linearizable:
        reason = type(ctrl).not_linearizable or "its class declares linearizable = False"
        notes.append(f"{ctrl.name.upper()}: {reason}; no linearisation, no margins.")
    else:
        for s in scens:
            for t, angle, rate in reference_points(s, n_points) if n_points else []:
                op = sliding_point(ctrl, rig, angle, rate, s.load_mass)
                points.append(_point(s.name, t, op))
        mid = 0.5 * (env.theta[0] + env.theta[1])
        masses = sorted({s.load_mass for s in scens})
        scans = [speed_scan(ctrl, rig, mid, mass) for mass in masses] if scan else []
        if sweep:
            for mass in masses:
                sweeps.append(sample_time_sweep(ctrl, rig, mid, 0.0, mass))
            for s in scens:
                fastest = max(reference_points(s, max(n_points, 8)), key=lambda p: abs(p[2]))
                sweeps.append(sample_time_sweep(ctrl, rig, fastest[1], fastest[2], s.load_mass))
    if th.Gamma[np.argmin(np.abs(th.omega - o.omega))] <= 0:
        notes.append(
            f"Theorem 1 gives no bound at ω = {o.omega:g} rad/s: Γ_ESMO < 0 until "
            f"ω = {th.omega_positive[0][0]:.3g} rad/s (Q = I), mostly because of "
            f"½ λ1 C1² with C1 = {lip.C1:.4g} 1/s, the friction slope at standstill."
            if th.omega_positive
            else f"Theorem 1 gives no bound at ω = {o.omega:g} rad/s (Γ_ESMO < 0 everywhere)."
        )
    return AnalysisReport(
        controller=ctrl,
        rig=rig,
        sample_time=ts,
        envelope=env,
        lipschitz=lip,
        disturbances=dist,
        theorem1=th,
        theorem1_opt_threshold=omega_threshold_optimal_q(lip),
        boundary_layer=bl,
        points=points,
        sweeps=sweeps,
        speed_scans=scans,
        notes=notes,
    )


def _point(name: str, t: float, op: OperatingPoint) -> PointResult:
    lin = op.linearize()
    ev = lin.eigenvalues
    return PointResult(
        scenario=name,
        t=t,
        angle=op.angle,
        rate=op.rate,
        load_mass=op.load_mass,
        radius=lin.spectral_radius,
        loop_radius=lin.loop_radius,
        dominant=ev[:4],
        margins=margins(lin),
        residual=op.residual,
        linearization=lin,
    )


# ----- formatting helpers ----------------------------------------------------------------
def _A() -> np.ndarray:
    from ehakit.analysis.theorem1 import A

    return A


def _clean(obj):
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    if isinstance(obj, (np.floating, float)):
        return float(obj)  # non-finite: ehakit.jsonio's convention when written
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    return obj


def _cplx(a: np.ndarray) -> list[list[float]]:
    return [[float(np.real(x)), float(np.imag(x))] for x in np.asarray(a)]


def _g(x: float) -> str:
    return "inf" if math.isinf(x) else f"{x:.4g}"


def _ms(t: float) -> str:
    return "inf" if math.isinf(t) else f"{t * 1e3:.4g} ms"


def _ms_bound(t: float, grid: np.ndarray) -> str:
    if math.isinf(t):
        return f"> {grid.max() * 1e3:.3g} ms (grid end)"
    if t == 0.0:
        return f"unstable already at {grid.min() * 1e3:.3g} ms"
    return _ms(t)


def _fmt_c(a) -> str:
    out = []
    for x in np.asarray(a):
        if abs(np.imag(x)) < 1e-9 * max(1.0, abs(x)):
            out.append(f"{np.real(x):.5g}")
        else:
            out.append(f"{np.real(x):.5g}{np.imag(x):+.5g}j")
    return "[" + ", ".join(out) + "]"


def _fmt_r(a) -> str:
    return "[" + ", ".join(f"{x:.5g}" for x in a) + "]"


def _fmt_mat(m: np.ndarray) -> str:
    return "[" + "; ".join(" ".join(f"{x:.4g}" for x in row) for row in m) + "]"


def _fmt_interval(iv: tuple[float, float]) -> str:
    return f"({iv[0]:.5g}, {iv[1]:.5g}) 1/s"


def _fmt_intervals(ivs) -> str:
    if not ivs:
        return "(none)"
    return ", ".join(f"({a:.4g}, {b:.4g})" for a, b in ivs)
