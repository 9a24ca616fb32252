"""Operating points of the sampled loop, and the sampling-time sweep.

An operating point "along the reference" is a **sliding point** (θ0, v0): the steady motion
through angle θ0 at constant speed v0 (v0 = 0: holding θ0), with the load of the scenario.
Along a sine the reference is locally such a ramp; its acceleration is neglected (at most
0.05 rad/s² in the slow scenarios, 3.4 rad/s² in the fast one, against friction and load
terms of tens of rad/s²).

The sliding point is built from the physics and then polished as a relative equilibrium
of the one-sample map: F(z, k) = z + Δ, where Δ moves only the angle and its estimate
by one sample of reference motion. Construction (truth plant, ideal motor):

* plant: θ0, v0, load pressure PL = (Ba v0 + Af Sf(v0) + m g r)/Da, the lower chamber at
  ``p_low_initial`` (the pressure level is trapped by the valves; any level is an
  equilibrium, this one is where a run starts), pump speed n = (Ct PL + Da v0)/Dp;
* ESMO: x^ = [θ0, v0, -f1(v0), -f2(θ0, v0, -f1(v0)) - g2(θ0) n] (sliding, no injection);
* ESMOBC: a1f = v0, a2f = -f1(v0); PID: the integral carries the command.

Newton steps (least squares, P2 held: F - I is singular along the trapped mean pressure)
remove what the design model and the truth disagree on.

This is different from linearising about the simulated trajectory itself
(:func:`simulated_points`): where steady sliding is unstable (the Stribeck branch of the
friction), the run settles on a stick-slip limit cycle, and the states it visits are not
operating points of anything.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ehakit.analysis.linearize import (
    Linearization,
    check_differentiable,
    jacobian,
    linearize_at,
)
from ehakit.analysis.loop import LoopMap, LoopState
from ehakit.control.base import Controller
from ehakit.model import f1, f2, g2, stribeck_shape
from ehakit.params.rig import Rig
from ehakit.plant import P1, P2, PUMP, THETA
from ehakit.reference import Sine
from ehakit.scenario import Scenario

T0 = 1.0  # s, time of the operating point within its (local-ramp) reference
RAMP_AMPLITUDE = 6.0  # rad, amplitude of the slow sine that stands in for a ramp


def sliding_scenario(angle: float, rate: float, load_mass: float, t0: float = T0) -> Scenario:
    """A reference that passes ``angle`` [rad] at ``rate`` [rad/s] with zero acceleration at
    ``t0`` [s]: a slow sine of amplitude 6 rad (a constant for ``rate`` = 0), so its rate
    changes by less than 0.2 % within ±0.3 s of ``t0`` at 1 rad/s."""
    if rate == 0.0:
        ref = Sine(amplitude_deg=0.0, frequency_hz=0.0, offset_deg=math.degrees(angle))
    else:
        w = abs(rate) / RAMP_AMPLITUDE
        phase = -w * t0 + (math.pi if rate < 0 else 0.0)
        ref = Sine(
            amplitude_deg=math.degrees(RAMP_AMPLITUDE),
            frequency_hz=w / (2 * math.pi),
            phase=phase,
            offset_deg=math.degrees(angle),
        )
    return Scenario(
        name=f"slide-{math.degrees(angle):.1f}deg-{rate:+.3g}rads",
        description="local ramp for linearisation about steady sliding",
        reference=ref,
        load_mass=load_mass,
        duration=t0 + 1.0,
        eval_window=1.0,
    )


def _guess(loop: LoopMap, rig: Rig, angle: float, rate: float, mass: float, k: int) -> LoopState:
    p = dataclasses.replace(rig.plant, mass=mass)
    pl = (p.Ba * rate + p.Af * stribeck_shape(rate, p.tau1, p.tau2) + p.load_torque) / p.Da
    low = p.p_low_initial
    n = (p.Ct * pl + p.Da * rate) / p.Dp
    x = np.zeros(5)
    x[THETA], x[1], x[PUMP] = angle, rate, n
    x[P1], x[P2] = (low + pl, low) if pl >= 0 else (low, low - pl)
    m = loop.model
    xh3 = -f1(m, rate)
    if loop.n_estimate == 0:
        xh = np.zeros(0)
    elif loop.observer_names == ("xh1", "xh2", "xh3", "xhe"):
        xh = np.array([angle, rate, xh3, -f2(m, angle, rate, xh3) - g2(m, angle) * n])
    else:
        raise ValueError(
            "sliding operating points are built for the ESMO's estimate (or no observer); "
            f"this loop's observer has slots {', '.join(loop.observer_names)}"
        )
    cs = loop.settings.steady_memory(rate, xh3, n)
    need = loop.controller_class.memory_size
    if cs.shape != (need,):  # the compiled step indexes memory unchecked: never pass less
        raise ValueError(
            f"controller {loop.controller_class.name!r}: steady_memory returned "
            f"{cs.size} slots, its memory_size is {need}"
        )
    return LoopState(x, cs, xh, np.full(loop.delay, n), k)


def _shift(loop: LoopMap, k: int) -> np.ndarray:
    """Δ: reference motion over sample k in the angle and the angle estimate."""
    from ehakit.reference import reference_at

    ts = loop.sample_time
    step = reference_at(loop.reference, (k + 1) * ts)[0] - reference_at(loop.reference, k * ts)[0]
    d = np.zeros(len(loop.names))
    d[loop.names.index("theta")] = step
    d[loop.names.index("xh1")] = step
    return d


def _residual_vector(loop: LoopMap, state: LoopState) -> np.ndarray:
    z = loop.pack(state)
    return loop.step(z, state) - z - _shift(loop, state.k)


def sliding_residual(loop: LoopMap, state: LoopState) -> float:
    """Distance from a relative equilibrium [-]: max_i |F(z) - z - Δ|_i / scale_i over all
    coordinates but the chamber pressures (see :func:`pressure_drift` for those)."""
    r = _residual_vector(loop, state) / loop.typical_scale()
    keep = [i for i, n in enumerate(loop.names) if n not in ("P1", "P2")]
    return float(np.max(np.abs(r[keep])))


def pressure_drift(loop: LoopMap, state: LoopState) -> tuple[float, float]:
    """(dP1/dt, dP2/dt) [Pa/s] left at the point: the trapped mean pressure leaking away
    through the closed valves (Newton holds P2, so it cannot remove this drift)."""
    r = _residual_vector(loop, state) / loop.sample_time
    return float(r[loop.names.index("P1")]), float(r[loop.names.index("P2")])


@dataclass(frozen=True)
class OperatingPoint:
    """A sliding point: ``angle`` [rad], ``rate`` [rad/s], ``load_mass`` [kg], the loop and
    its state, the Newton residual (scaled, see :func:`sliding_residual`) and the
    remaining pressure drift [Pa/s] (:func:`pressure_drift`)."""

    angle: float
    rate: float
    load_mass: float
    loop: LoopMap
    state: LoopState
    residual: float
    drift: tuple[float, float]

    def linearize(self, split: bool = True) -> Linearization:
        """:func:`ehakit.analysis.linearize.linearize_at` at this point."""
        return linearize_at(self.loop, self.state, split=split)


def sliding_point(
    controller: Controller,
    rig: Rig,
    angle: float,
    rate: float,
    load_mass: float,
    sample_time: float | None = None,
    newton_steps: int = 8,
    tol: float = 1e-9,
) -> OperatingPoint:
    """Steady sliding through ``angle`` [rad] at ``rate`` [rad/s] (see module docstring).

    ``sample_time`` [s] overrides the rig's (plant step kept, ESMO substeps kept).
    """
    scen = sliding_scenario(angle, rate, load_mass)
    loop = LoopMap.from_parts(controller, scen, rig, sample_time=sample_time)
    check_differentiable(loop)  # before the compiled step runs on states built for it
    k = round(T0 / loop.sample_time)
    state = _guess(loop, rig, angle, rate, load_mass, k)
    scale = loop.typical_scale()
    p2 = loop.names.index("P2")
    free = [i for i in range(len(loop.names)) if i != p2]
    res = sliding_residual(loop, state)
    for _ in range(newton_steps):
        if res < tol:
            break
        z = loop.pack(state)
        r = _residual_vector(loop, state) / scale
        J = (jacobian(loop, state) - np.eye(z.size)) * scale[None, :] / scale[:, None]
        dz = np.zeros_like(z)
        dz[free] = np.linalg.lstsq(J[:, free], -r, rcond=None)[0] * scale[free]
        trial = loop.unpack(z + dz, state)
        res_trial = sliding_residual(loop, trial)
        if not res_trial < res:
            break
        state, res = trial, res_trial
    return OperatingPoint(angle, rate, load_mass, loop, state, res, pressure_drift(loop, state))


def reference_points(scenario: Scenario, n: int = 8) -> list[tuple[float, float, float]]:
    """``n`` points (t [s], angle [rad], rate [rad/s]) evenly over the last reference
    period of ``scenario`` (its evaluation window)."""
    period = min(scenario.reference.period, scenario.eval_window)
    t = scenario.duration - period + period * np.arange(n) / n
    r, rd, _ = scenario.reference(t)
    return [(float(a), float(b), float(c)) for a, b, c in zip(t, r, rd, strict=True)]


def simulated_points(
    controller: Controller, scenario: Scenario, rig: Rig, times: list[float]
) -> tuple[LoopMap, list[LoopState]]:
    """States the loop actually passes through at ``times`` [s] running ``scenario``."""
    loop = LoopMap.from_parts(controller, scenario, rig)
    state = loop.initial_state()
    out = []
    for t in sorted(times):
        state = loop.run(state, round(t / loop.sample_time) - state.k)
        out.append(state)
    return loop, out


@dataclass(frozen=True)
class SpeedScan:
    """Stability of steady sliding against the sliding speed at one angle and load.

    ``rate`` [rad/s], ``loop_radius`` arrays; ``unstable`` lists the (low, high) speed
    intervals [rad/s] where the loop radius is >= 1 (stick-slip expected there).
    """

    angle: float
    load_mass: float
    rate: np.ndarray
    loop_radius: np.ndarray
    unstable: tuple[tuple[float, float], ...]


def speed_scan(
    controller: Controller,
    rig: Rig,
    angle: float,
    load_mass: float,
    rates: np.ndarray | None = None,
) -> SpeedScan:
    """Loop radius at sliding points through ``angle`` [rad] for each speed in ``rates``
    [rad/s] (default ±1.5 rad/s, 61 points, dense near zero)."""
    if rates is None:
        half = np.geomspace(1e-3, 1.5, 30)
        rates = np.concatenate([-half[::-1], [0.0], half])
    rates = np.asarray(rates, dtype=float)
    rad = np.array(
        [
            sliding_point(controller, rig, angle, float(v), load_mass)
            .linearize(split=False)
            .loop_radius
            for v in rates
        ]
    )
    bad = rad >= 1.0
    intervals = []
    i = 0
    while i < len(rates):
        if bad[i]:
            j = i
            while j + 1 < len(rates) and bad[j + 1]:
                j += 1
            intervals.append((float(rates[i]), float(rates[j])))
            i = j + 1
        else:
            i += 1
    return SpeedScan(angle, load_mass, rates, rad, tuple(intervals))


# ----- sampling-time sweep --------------------------------------------------------------
@dataclass(frozen=True)
class SampleTimeSweep:
    """Spectral radius of Φ against the sampling time at one sliding point.

    ``ts`` [s]; ``radius`` (slow modes excluded) and ``loop_radius`` (also without a
    baseline's monitoring ESMO) arrays. ``ts_max`` [s] is the largest Ts below which the
    whole sampled system is stable at every swept Ts (first crossing of 1, bisected to
    ``rtol``; inf if none, 0 if already unstable at the smallest Ts); ``ts_max_loop`` the
    same for ``loop_radius`` (equal for ESMOBC). ``angle`` [rad], ``rate`` [rad/s],
    ``load_mass`` [kg]; ``observer_substeps`` and ``plant_step`` [s] were held fixed.
    """

    ts: np.ndarray
    radius: np.ndarray
    loop_radius: np.ndarray
    ts_max: float
    ts_max_loop: float
    angle: float
    rate: float
    load_mass: float
    observer_substeps: int
    plant_step: float


def radii_at(
    controller: Controller, rig: Rig, angle: float, rate: float, mass: float, ts: float
) -> tuple[float, float]:
    """(spectral radius, loop radius) at the sliding point for sampling time ``ts`` [s];
    ``(inf, inf)`` if one sample of the loop at ``ts`` breaks the plant while the point is
    sought (no sliding point there: the sampled loop is unusable at that period)."""
    from ehakit.sim.run import SimulationError

    try:
        point = sliding_point(controller, rig, angle, rate, mass, sample_time=ts)
    except SimulationError:
        return math.inf, math.inf
    lin = point.linearize(split=False)
    return lin.spectral_radius, lin.loop_radius


def _first_crossing(grid: np.ndarray, radii: np.ndarray, rad, rtol: float) -> float:
    bad = np.nonzero(~(radii < 1.0))[0]
    if not bad.size:
        return math.inf
    i = int(bad[0])
    if i == 0:
        return 0.0
    a, b = float(grid[i - 1]), float(grid[i])
    while b / a - 1.0 > rtol:
        mid = math.sqrt(a * b)
        if rad(mid) < 1.0:
            a = mid
        else:
            b = mid
    return a


def sample_time_sweep(
    controller: Controller,
    rig: Rig,
    angle: float,
    rate: float,
    load_mass: float,
    ts_grid: np.ndarray | None = None,
    rtol: float = 1e-3,
) -> SampleTimeSweep:
    """Sweep Ts (default 0.2..20 ms, 25 points) and bisect the first crossing of radius 1.

    The sliding point is re-solved at every Ts; the ESMO keeps its ``substeps`` per
    sample (its Euler step grows with Ts) and the plant its RK4 step.
    """
    grid = np.geomspace(2e-4, 2e-2, 25) if ts_grid is None else np.asarray(ts_grid, float)
    pairs = np.array([radii_at(controller, rig, angle, rate, load_mass, float(t)) for t in grid])

    def whole(t: float) -> float:
        return radii_at(controller, rig, angle, rate, load_mass, t)[0]

    def loop_only(t: float) -> float:
        return radii_at(controller, rig, angle, rate, load_mass, t)[1]

    loop = sliding_point(controller, rig, angle, rate, load_mass).loop
    return SampleTimeSweep(
        ts=grid,
        radius=pairs[:, 0],
        loop_radius=pairs[:, 1],
        ts_max=_first_crossing(grid, pairs[:, 0], whole, rtol),
        ts_max_loop=_first_crossing(grid, pairs[:, 1], loop_only, rtol),
        angle=angle,
        rate=rate,
        load_mass=load_mass,
        observer_substeps=int(loop.observer[4]),
        plant_step=loop.sample_time / loop.substeps,
    )
