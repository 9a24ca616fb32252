"""The operating envelope the analysis is valid over, and the disturbance bounds δ1, γ2.

Theorem 1 needs Lipschitz constants of f1 and f2 "over the operating range" and bounds on
the lumped disturbances, ``|d1| <= δ1`` and ``|d/dt d2| = |h2| <= γ2``. The paper gives none
of them. ehakit states the envelope explicitly (:class:`Envelope`) and measures δ1 and γ2
from simulations of the rig (:func:`disturbance_bounds`), because the true disturbances
exist only in a plant, not in the design model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehakit.control.base import Controller
from ehakit.params.rig import ModelParams, Rig
from ehakit.scenario import Scenario, load_scenario, scenario_names


@dataclass(frozen=True)
class Envelope:
    """Ranges of the design-model state the analysis covers.

    ``theta`` [rad], ``omega`` [rad/s] and ``x3`` [rad/s²] are (low, high) pairs.
    """

    theta: tuple[float, float]
    omega: tuple[float, float]
    x3: tuple[float, float]
    source: str = ""

    @classmethod
    def from_scenarios(
        cls,
        scenarios: list[Scenario] | None = None,
        model: ModelParams | None = None,
        rig: Rig | None = None,
        speed_margin: float = 2.0,
    ) -> Envelope:
        """The envelope of the given scenarios (default: the three shipped ones).

        * angle: the range the references span (the actuator follows them);
        * speed: ``±speed_margin`` times the largest reference rate (observer estimates and
          tracking transients go beyond the reference rate; the friction slope peaks at
          zero speed, which the range always contains);
        * x3 = Da PL / Ja: ``±Da p_relief / Ja``, the largest load pressure the relief valves
          allow (with the rig's relief setting; 10 MPa if no rig is given).
        """
        scens = scenarios or [load_scenario(n) for n in scenario_names()]
        model = model or ModelParams()
        lo, hi, rate = math.inf, -math.inf, 0.0
        for s in scens:
            t = np.linspace(0.0, min(s.duration, s.reference.period), 2001)
            r, rd, _ = s.reference(t)
            lo, hi = min(lo, float(r.min())), max(hi, float(r.max()))
            rate = max(rate, float(np.abs(rd).max()))
        p_relief = rig.plant.relief_setting if rig is not None else 1e7
        x3 = model.Da * p_relief / model.Ja
        vmax = speed_margin * rate
        names = ", ".join(s.name for s in scens)
        return cls(
            theta=(lo, hi),
            omega=(-vmax, vmax),
            x3=(-x3, x3),
            source=f"scenarios {names}; speed x{speed_margin:g} the largest reference rate; "
            f"x3 to the relief setting {p_relief:.3g} Pa",
        )

    def describe(self) -> str:
        """One line with the ranges in degrees, rad/s and rad/s²."""
        return (
            f"theta {math.degrees(self.theta[0]):.1f}..{math.degrees(self.theta[1]):.1f} deg, "
            f"omega {self.omega[0]:.3g}..{self.omega[1]:.3g} rad/s, "
            f"x3 {self.x3[0]:.4g}..{self.x3[1]:.4g} rad/s²"
        )


@dataclass(frozen=True)
class DisturbanceBounds:
    """Measured bounds on the lumped disturbances of eq. (6).

    ``delta1`` bounds |d1| [rad/s²]; ``gamma2`` bounds |h2| = |d d2/dt| [rad/s⁴], taken as
    the largest change of the logged d2 between samples divided by Ts (d2 jumps where u
    does, so this is the sampled-data reading of a derivative). ``per_scenario`` holds
    ``(name, max|d1|, max|h2|, 99th percentile |h2|)`` for each run.
    """

    delta1: float
    gamma2: float
    gamma2_p99: float
    per_scenario: tuple[tuple[str, float, float, float], ...]
    window: str


def disturbance_bounds(
    controller: Controller,
    rig: Rig,
    scenarios: list[Scenario] | None = None,
    window: str = "eval",
) -> DisturbanceBounds:
    """Simulate each scenario and bound d1 and h2 = d2' over it.

    ``window="eval"`` uses each scenario's evaluation window (steady state, as the
    paper's tables); ``"run"`` the whole run after the first 0.5 s.
    """
    from ehakit.sim.run import SimulationError, simulate

    scens = scenarios or [load_scenario(n) for n in scenario_names()]
    rows = []
    for s in scens:
        try:
            r = simulate(controller, s, rig)
        except SimulationError as exc:  # say which run of the analysis it was
            reason = f"{exc.reason}; in {controller.name} on {s.name}, run to bound d1 and d2'"
            raise SimulationError(reason, exc.time, exc.state) from None
        start = r.eval_start if window == "eval" else round(0.5 / rig.timing.sample_time)
        d1 = r["d1"][start:]
        h2 = np.abs(np.diff(r["d2"][start:])) / rig.timing.sample_time
        rows.append(
            (s.name, float(np.abs(d1).max()), float(h2.max()), float(np.quantile(h2, 0.99)))
        )
    return DisturbanceBounds(
        delta1=max(r[1] for r in rows),
        gamma2=max(r[2] for r in rows),
        gamma2_p99=max(r[3] for r in rows),
        per_scenario=tuple(rows),
        window=window,
    )
