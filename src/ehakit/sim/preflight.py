"""Checks before (and right after) a run: refuse what would be meaningless, warn the rest.

- **Memory** (:func:`check_memory`): the arrays a run allocates (log, noise) are estimated
  from the sample count before anything is allocated; a run that needs more than
  :data:`MEMORY_LIMIT` bytes is refused with the number.
- **RK4 stability** (:func:`rk4_bound`): the plant's fixed-step RK4 at h = Ts/substeps is
  stable only if |R(h λ)| <= 1 for every mode λ of the plant, R(z) = 1 + z + z²/2 + z³/6 +
  z⁴/24 (|h λ| <= 2.79 on the negative real axis, 2.83 on the imaginary axis). The modes are
  the eigenvalues of the plant's Jacobian at the states a scenario visits (rest and moving
  at the reference's top speed, at its angle extremes, with the load held): the hydraulic
  resonance (ωh² = β Da² (1/V1 + 1/V2)/J), the leakage and valve time constants (β C/V),
  friction (its slope at zero speed, Af (tau1 - tau2)/J, about 4500 1/s on the default
  rig). A rig below the bound is refused with the smallest stable substeps; RK4 there
  gives a wrong answer with exit 0 (default rig, substeps = 1: ESMOBC slow-light Me 30.7°
  against 0.45°). The bound is necessary, not sufficient: the sampled closed loop can need
  more (docs/reliability.md, "Where the bound is not enough").
- **Nyquist**: a reference at or above half the controller's sampling rate aliases (the
  controller sees a constant or a slower sine) and is refused; above a tenth, a warning.
- **Observer** (every controller that runs one, a monitor too): the observer declares its
  own limits (:meth:`ehakit.Observer.pre_run_warnings`). The ESMO: inside the tanh
  boundary layer it is linear with fast gain L = eta/eps; its error polynomial
  s⁴ + L (s + ω)³ is Hurwitz only for L > 9ω/8, and its forward-Euler update at
  h = Ts/observer.substeps is stable only if |1 + h λ| < 1 for its poles. Either failing
  is a warning naming the substeps needed: it is the controller as configured (on a rig it
  would behave the same). PID at Ts = 3.5 ms (one step) ended with NaN at 6.2 s: its
  ESMO monitor's update is unstable above 1.49 ms; the plant-PID loop itself stays stable
  there (loop radius 0.977-0.9998 at the sliding points of ``ehakit analyze``).
- **Relief valves** (:func:`check_relief`, after a run): a run that took a chamber past its
  relief valve's cracking pressure is refused if RK4 is unstable for the valve's mode
  there (a relief valve part-way open is the stiffest thing in the plant; beta = 1e10
  needs ~40 substeps there, the shipped rigs 4-6).
- **Saturation** (:func:`check_result`, after a run): a command at the pump limit for more
  than :data:`AT_LIMIT_SHARE` (5 %) of the index window gets a warning (a reader would
  question it: the paper describes smooth commands); from :data:`PINNED_SHARE` (95 %) on,
  the warning says the indexes measure the pump, not the controller.
- **Estimates** (:func:`check_result`, after a run of a controller that reads the ESMO): an
  estimate whose error rms over the index window exceeds
  :data:`ehakit.estimation.EXPLAINS_NOTHING` (half) of its target's rms explains nothing
  of it (:func:`ehakit.estimation.error_ratios`): a warning naming the estimate.

:func:`check_run` raises :class:`PreflightError` (a ParameterError, exit 2) for a refusal
and returns the warnings (strings) for ``results.json`` / ``--json`` ``"warnings"``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ehakit.params.spec import ParameterError

#: Largest memory [bytes] one run may need (log, noise and the index temporaries).
MEMORY_LIMIT = 2 * 2**30
#: Share of the index window at the pump limit above which a run is warned about.
AT_LIMIT_SHARE = 0.05
#: Share of the evaluation window at the pump limit from which the command counts as pinned.
PINNED_SHARE = 0.95


class PreflightError(ParameterError):
    """A run refused before it starts because its answer would be meaningless."""


# ----------------------------------------------------------------------------- memory
def run_bytes(n_steps: int, log_columns: int, noise: bool) -> int:
    """Bytes one run allocates for ``n_steps`` samples: the float64 log of ``log_columns``,
    the noise stream, and about three columns of temporaries for the indexes."""
    return int(n_steps) * 8 * (int(log_columns) + (1 if noise else 0) + 3)


def check_memory(n_steps: int, log_columns: int, noise: bool, sample_time: float) -> None:
    """Refuse (before allocating) a run whose arrays would exceed :data:`MEMORY_LIMIT`."""
    need = run_bytes(n_steps, log_columns, noise)
    if need > MEMORY_LIMIT:
        longest = MEMORY_LIMIT // run_bytes(1, log_columns, noise) * sample_time
        raise PreflightError(
            f"this run would need {need / 2**30:.1f} GiB of memory ({n_steps:,} samples x "
            f"{log_columns} logged columns at Ts = {sample_time:g} s); the limit is "
            f"{MEMORY_LIMIT / 2**30:.0f} GiB: keep scenario.duration <= {longest:,.0f} s or "
            "raise timing.sample_time"
        )


# ----------------------------------------------------------------------------- RK4
def rk4_gain(z: np.ndarray) -> np.ndarray:
    """|R(z)| of the classical RK4 step for z = h λ."""
    return np.abs(1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24)


@dataclasses.dataclass(frozen=True)
class RK4Bound:
    """The plant's stiffest mode and the RK4 substeps it needs at the rig's sample time."""

    eigenvalue: complex  # [1/s]
    mode: str  # the state that dominates the mode
    state: tuple[float, ...]  # where (theta, omega, P1, P2, n)
    min_substeps: int  # smallest stable substeps at timing.sample_time (0: none <= 10000)
    hydraulic_natural_frequency: float  # ωh at the start position [rad/s]


_PRESSURE = "pressure (oil compliance, leakage, valves)"
_MODE_NAMES = ("angle", "speed (friction, hydraulic resonance)", f"chamber 1 {_PRESSURE}",
               f"chamber 2 {_PRESSURE}", "pump speed")  # fmt: skip


def _jacobian(x: np.ndarray, u: float, p: np.ndarray) -> np.ndarray:
    from ehakit.plant import plant_rhs

    J = np.zeros((5, 5))
    f_plus, f_minus = np.zeros(5), np.zeros(5)
    for j in range(5):
        step = 1e-6 * max(abs(x[j]), 1.0 if j < 2 else 1e3)
        xp, xm = x.copy(), x.copy()
        xp[j] += step
        xm[j] -= step
        plant_rhs(xp, u, p, f_plus)
        plant_rhs(xm, u, p, f_minus)
        J[:, j] = (f_plus - f_minus) / (2 * step)
    return J


def _visited_states(plant, scenario) -> list[tuple[np.ndarray, float]]:
    """(state, held command) at rest and moving, at the start and the reference extremes."""
    from ehakit.plant import initial_state

    ref = scenario.reference
    t = np.linspace(0.0, min(scenario.duration, ref.period if math.isfinite(ref.period)
                                                 else scenario.duration), 257)  # fmt: skip
    angle, rate, _ = ref(t)
    # Angles past half the stroke are left out: a reference that goes there is a run that
    # hits the end stop (reported as diverged), not one RK4 must resolve.
    lo = -0.5 * plant.V01 / plant.Da
    hi = 0.5 * plant.V02 / plant.Da
    angles = {float(np.clip(a, lo, hi)) for a in (angle[0], angle.min(), angle.max())}
    top = float(np.max(np.abs(rate))) if rate.size else 0.0
    creep = 3.0 / max(plant.tau1, 1e-9)  # just outside the friction stick band
    gate = 1.5 * plant.pocv_speed_open  # pump turning: V1/V2 open, pump leakage acting
    # The lower chamber from its preset up to half the relief setting: entrained air
    # stiffens towards beta as the pressure rises, so the stiffest modes sit high.
    lows = {plant.p_low_initial, 2e6, 0.5 * plant.relief_setting}
    states = []
    for a in sorted(angles):
        x0 = initial_state(plant, a)
        for w in {0.0, creep, -creep, top, -top}:
            n = plant.Da * w / plant.Dp
            n = math.copysign(max(abs(n), gate), w if w else 1.0)
            n = max(-plant.pump_speed_max, min(plant.pump_speed_max, n))
            # Pressure difference that moves the load at w: viscous, Coulomb and gravity.
            coulomb = math.copysign(plant.Af, w) if w else 0.0
            pl = (plant.Ba * w + coulomb + plant.load_torque) / plant.Da
            for low in sorted(v for v in lows if v < plant.relief_setting):
                x = x0.copy()
                x[1], x[4] = w, n
                x[2], x[3] = (low + pl, low) if pl >= 0 else (low, low - pl)
                states.append((x, n))
    return states


def rk4_bound(rig, scenario, max_substeps: int = 10000) -> RK4Bound:
    """The plant's stiffest mode over the scenario's states and the substeps RK4 needs.

    Cached on the numbers it depends on (plant, sample time, reference, load), so the
    runs of one rig and scenario (e.g. the four controllers of ``reproduce``) pay once.
    """
    from ehakit.plant import pack_plant

    plant = dataclasses.replace(rig.plant, mass=scenario.load_mass)
    key = (pack_plant(plant).tobytes(), rig.timing.sample_time, scenario.reference.pack().tobytes(),
           scenario.duration, max_substeps)  # fmt: skip
    if key not in _BOUNDS:
        if len(_BOUNDS) > 256:
            _BOUNDS.clear()
        _BOUNDS[key] = _rk4_bound(plant, rig.timing.sample_time, scenario, max_substeps)
    return _BOUNDS[key]


_BOUNDS: dict[tuple, RK4Bound] = {}


def _min_substeps(lam: np.ndarray, ts: float, max_substeps: int) -> int:
    """Smallest substeps m with |R(ts λ / m)| <= 1 for every λ (0: none <= max_substeps)."""
    lo = 1
    while lo <= max_substeps:  # blocks of candidates; usually the first block decides
        ms = np.arange(lo, min(lo * 4, max_substeps + 1))
        ok = np.all(rk4_gain(ts * lam[None, :] / ms[:, None]) <= 1.0 + 1e-9, axis=1)
        if ok.any():
            return int(ms[np.argmax(ok)])
        lo = int(ms[-1]) + 1
    return 0


def _rk4_bound(plant, ts: float, scenario, max_substeps: int) -> RK4Bound:
    from ehakit.plant import pack_plant

    p = pack_plant(plant)
    lams, where = [], []
    for x, u in _visited_states(plant, scenario):
        jac = _jacobian(x, u, p)
        if not np.isfinite(jac).all():  # the run will stop there and say so itself
            continue
        ev, vec = np.linalg.eig(jac)
        for k in range(ev.size):
            if np.isfinite(ev[k]) and ev[k].real < 0:
                lams.append(ev[k])
                scale = np.array([1.0, 1.0, 1e-6, 1e-6, 1e-2])  # compare rad, rad/s, MPa, 100 rad/s
                where.append((x, int(np.argmax(np.abs(vec[:, k]) * scale))))
    lam = np.array(lams, dtype=complex)
    min_m = _min_substeps(lam, ts, max_substeps)
    k = int(np.argmax(np.abs(lam))) if lam.size else 0
    x, state = where[k] if where else (np.zeros(5), 0)
    x0 = dataclasses.replace(plant)
    v1, v2 = x0.V01 + x0.Da * scenario.start_angle, x0.V02 - x0.Da * scenario.start_angle
    wh = math.sqrt(plant.beta * plant.Da**2 * (1 / v1 + 1 / v2) / plant.inertia)
    return RK4Bound(
        eigenvalue=complex(lam[k]) if lam.size else 0j,
        mode=_MODE_NAMES[state],
        state=tuple(float(v) for v in x),
        min_substeps=min_m,
        hydraulic_natural_frequency=wh,
    )


def check_rk4(rig, scenario) -> None:
    """Refuse a rig whose ``timing.substeps`` is below the RK4 stability bound."""
    b = rk4_bound(rig, scenario)
    sub = int(rig.timing.substeps)
    ts = rig.timing.sample_time
    if b.min_substeps and sub >= b.min_substeps:
        return
    lam = b.eigenvalue
    need = (
        f"timing.substeps >= {b.min_substeps}"
        if b.min_substeps
        else "more than 10000 substeps (a smaller timing.sample_time)"
    )
    raise PreflightError(
        f"timing.substeps = {sub} (RK4 step {ts / sub:.3g} s) is too few: the plant's RK4 "
        f"integration would be unstable; its stiffest mode ({b.mode}, eigenvalue "
        f"{lam.real:.4g}{lam.imag:+.4g}j 1/s, |h lambda| = {abs(lam) * ts / sub:.2f}; "
        f"hydraulic natural frequency {b.hydraulic_natural_frequency:.0f} rad/s) needs "
        f"{need} at timing.sample_time = {ts:g} s; the run would give a wrong answer"
    )


# ----------------------------------------------------------------------------- the rest
def check_nyquist(rig, scenario) -> list[str]:
    """Refuse a reference whose highest frequency (every kind declares it:
    ``top_frequency``; a sine's frequency, a multisine's top tone, where a chirp's sweep
    ends, a smoothed step's 1/(2 transition)) is at or above the controller's Nyquist
    frequency; warn above a tenth of the sampling rate."""
    f, what = scenario.reference.top_frequency(scenario.duration)
    fs = 1.0 / rig.timing.sample_time
    if f >= fs / 2:
        raise PreflightError(
            f"{what}: at or above the controller's Nyquist frequency {fs / 2:g} Hz "
            f"(timing.sample_time = {rig.timing.sample_time:g} s): the sampled reference "
            "aliases and the indexes mean nothing"
        )
    if f > fs / 10:
        return [
            f"{what}: fewer than 10 controller samples per period (fs = {fs:g} Hz): expect "
            "large sampling errors"
        ]
    return []


def check_observer(controller, rig) -> list[str]:
    """Warnings for observer settings outside the observer's stable range at the rig's
    sample time, as the observer declares them (:meth:`ehakit.Observer.pre_run_warnings`;
    the ESMO's: Hurwitz bound and forward-Euler step). Also for an observer a controller
    runs only as a monitor (PID's ESMO): its estimate overflowing stops the run."""
    obs = controller.active_observer
    out = obs.pre_run_warnings(rig.timing.sample_time)
    if out and type(controller).uses_observer != obs.name:
        out = [
            f"{w} (the {obs.name.upper()} runs beside {controller.name} as a monitor; if its "
            "estimate overflows, the run stops)"
            for w in out
        ]
    return out


def check_start(plant, scenario) -> None:
    """Refuse a scenario that starts outside the actuator's stroke (where a chamber volume
    would be below :data:`ehakit.plant.MIN_VOLUME_SHARE` of its dead volume). A reference
    that leaves the stroke later is run: it stops at the end stop as a diverged run."""
    from ehakit.plant import MIN_VOLUME_SHARE

    theta0 = scenario.start_angle
    lo = -(1 - MIN_VOLUME_SHARE) * plant.V01 / plant.Da
    hi = (1 - MIN_VOLUME_SHARE) * plant.V02 / plant.Da
    if not lo < theta0 < hi:
        raise ParameterError(
            f"scenario starts at {math.degrees(theta0):.1f} deg, outside the actuator's range "
            f"({math.degrees(lo):.1f}, {math.degrees(hi):.1f}) deg set by plant.V01/V02/Da"
        )


def check_rig_scenario(rig, scenario) -> list[str]:
    """The checks that depend on the rig and the scenario only (the start inside the
    stroke, Nyquist, RK4 stability): raises for a refusal, returns the warnings. A batch of
    controllers and gain readings on one rig and scenario needs them once."""
    check_start(rig.plant, scenario)
    warnings = check_nyquist(rig, scenario)
    check_rk4(rig, scenario)
    return warnings


def check_run(controller, scenario, rig) -> list[str]:
    """Every check that needs no simulation: raises :class:`PreflightError` for a
    refusal, returns the warnings."""
    return check_rig_scenario(rig, scenario) + check_observer(controller, rig)


def check_relief(rig, scenario, log: np.ndarray, max_substeps: int = 10000) -> None:
    """Refuse a finished run that opened a relief valve where RK4 is unstable.

    A relief valve part-way open (between cracking and full open) has a flow gain that,
    times beta/V, is the plant's stiffest mode; only runs that reach the relief pressure
    (a saturated command does) have it, so it is checked on the log, at the angles where a
    chamber was above its cracking pressure (``log``: :data:`ehakit.sim.kernel.FULL_COLUMNS`).
    Measured: at beta = 1e10 ESMOBC's slow-light Me was 0.508 deg at 10 substeps against
    0.19-0.25 deg at 20-80; the relief mode there has |h lambda| = 11 at 10 substeps.
    """
    from ehakit.plant import initial_state, pack_plant
    from ehakit.sim.kernel import COL

    plant = dataclasses.replace(rig.plant, mass=scenario.load_mass)
    crack = plant.p_tank + plant.relief_setting
    opened = (log[:, COL["p1"]] > crack) | (log[:, COL["p2"]] > crack)
    if not opened.any():
        return
    p = pack_plant(plant)
    theta = log[opened, COL["theta"]]
    lams = []
    for angle in {float(theta.min()), float(theta.max())}:
        x0 = initial_state(plant, angle)
        for chamber in (2, 3):
            for share in (0.25, 0.5, 0.75):
                x = x0.copy()
                x[chamber] = crack + share * plant.relief_override
                jac = _jacobian(x, 0.0, p)
                if np.isfinite(jac).all():
                    lams += [v for v in np.linalg.eigvals(jac) if np.isfinite(v) and v.real < 0]
    ts, sub = rig.timing.sample_time, int(rig.timing.substeps)
    need = _min_substeps(np.array(lams, dtype=complex), ts, max_substeps) if lams else 1
    if need and sub >= need:
        return
    k = int(np.argmax(opened))
    worst = max(lams, key=abs)
    raise PreflightError(
        f"timing.substeps = {sub} is too few for this run: at t = {log[k, COL['t']]:.3f} s "
        f"a chamber passed its relief valve's cracking pressure ({crack / 1e6:.3g} MPa), "
        f"where the valve's mode (eigenvalue {worst.real:.4g} 1/s, |h lambda| = "
        f"{abs(worst) * ts / sub:.2f}) makes the plant's RK4 unstable; the answer would be "
        f"wrong: use timing.substeps >= {need or f'{max_substeps}+'}"
    )


def limit_warning(share: float | None, u_limit: float) -> list[str]:
    """The warning for a command at the pump limit ``u_limit`` [rad/s] for ``share`` of the
    index window (none up to :data:`AT_LIMIT_SHARE`)."""
    if share is None or not share > AT_LIMIT_SHARE:
        return []
    if share >= PINNED_SHARE:
        why = "the indexes measure the pump limit, not the controller"
    else:
        why = "for that time the indexes measure the pump limit, not the control law"
    return [
        f"the command sat at the pump limit ({u_limit:g} rad/s) for {100 * share:.0f} % of "
        f"the index window (warned above {100 * AT_LIMIT_SHARE:.0f} %): {why}"
    ]


def estimate_warnings(ratios) -> list[str]:
    """Warnings for the ESMO estimates whose error ratio (``{"xh2": rms(err)/rms(target),
    ...}``, :func:`ehakit.estimation.error_ratios`) exceeds
    :data:`~ehakit.estimation.EXPLAINS_NOTHING`."""
    from ehakit.estimation import EXPLAINS_NOTHING, PAPER_FIGURES, TARGET_LABELS

    out = []
    for name, ratio in ratios.items():
        ratio = float(ratio)
        if ratio > EXPLAINS_NOTHING:
            out.append(
                f"the ESMO's estimate {name} (cf. Fig. {PAPER_FIGURES[name]}) misses its target "
                f"{TARGET_LABELS[name]} by an error rms of {ratio:.2f} x the target's rms over "
                f"the index window (warned above {EXPLAINS_NOTHING:g}; an estimate of 0 scores 1)"
            )
    return out


def run_estimate_ratios(result) -> dict[str, float]:
    """The error ratio of each ESMO estimate over a finished run's index window
    (``{}`` for a controller whose law does not read the ESMO)."""
    if getattr(type(result.controller), "uses_observer", None) != "esmo":
        return {}
    from ehakit.estimation import error_ratios

    ratios = error_ratios(
        result, result.controller.model, result.rig.timing.sample_time, result.eval_start
    )
    return {name: float(value) for name, value in ratios.items()}


def check_result(result) -> list[str]:
    """Warnings about a finished run: a command at the pump limit for more than
    :data:`AT_LIMIT_SHARE` of the index window, an ESMO estimate that explains nothing."""
    out = limit_warning(result.metrics().get("sat_frac"), result.u_limit)
    return out + estimate_warnings(run_estimate_ratios(result))


__all__ = [
    "AT_LIMIT_SHARE",
    "MEMORY_LIMIT",
    "PINNED_SHARE",
    "PreflightError",
    "RK4Bound",
    "check_memory",
    "check_nyquist",
    "check_observer",
    "check_relief",
    "check_result",
    "check_rig_scenario",
    "check_rk4",
    "check_run",
    "check_start",
    "estimate_warnings",
    "limit_warning",
    "rk4_bound",
    "run_bytes",
    "run_estimate_ratios",
]
