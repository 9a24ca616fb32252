"""Identification experiments: references that make a log informative (``ehakit excite``).

An EHA under load cannot run open loop for long, so the experiment is a *reference* for
the user's own stabilising controller; the logged command is then replayed through the
model (:mod:`ehakit.ident.replay`). What makes the log informative for the parameters:

* reversals and slow stretches (friction: Coulomb level, Stribeck hump, deadband);
* fast stretches up to the loop's bandwidth (inertia, oil stiffness, motor lag);
* sustained load pressure while moving slowly (leakage against pump displacement).

Three kinds: ``multisine`` (log-spaced tones, amplitudes falling as 1/f so every tone
moves the shaft at a similar speed, Schroeder phases for a low crest factor, a 2 s
fade-in), ``chirp`` (a linear sweep f_min → f_max) and ``prbs`` (random multilevel steps,
each a smooth quintic transition, holds between 1/f_max and min(1/(2 f_min), 4 s)). Every design
is checked against the rig's travel and speed before it is written.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehakit.params.rig import Rig
from ehakit.params.spec import ParameterError
from ehakit.reference import Chirp, Multisine, SmoothSteps, reference_to_dict
from ehakit.scenario import Scenario

KINDS = ("multisine", "chirp", "prbs")
TRAVEL_MARGIN = 0.9  # share of the actuator's travel the reference may use
SPEED_SHARE = 0.5  # share of the pump-limited speed the reference may ask for


@dataclass(frozen=True)
class Design:
    """What the user asked for: kind, length, amplitude and band (angles in degrees)."""

    kind: str = "multisine"
    duration: float = 60.0
    amplitude_deg: float = 15.0
    center_deg: float = 35.0
    f_min: float = 0.05
    f_max: float = 2.0
    tones: int = 12
    seed: int = 0
    load_mass: float = 1.0


def limits(rig: Rig) -> tuple[float, float, float]:
    """(lowest, highest angle [deg], highest speed [deg/s]) a reference may ask of the rig."""
    p = rig.plant
    lo = -p.V01 / p.Da * TRAVEL_MARGIN
    hi = p.V02 / p.Da * TRAVEL_MARGIN
    speed = SPEED_SHARE * p.pump_speed_max * p.Dp / p.Da
    return math.degrees(lo), math.degrees(hi), math.degrees(speed)


MAX_TONES = 1000  # multisine tones (each its own frequency on the record's grid)


def design(d: Design, rig: Rig) -> Scenario:
    """The experiment as a scenario (reference, load, duration), checked against the rig."""
    if d.kind not in KINDS:
        raise ParameterError(f"--kind {d.kind!r} is unknown; choose {', '.join(KINDS)}")
    if not 0 < d.duration < math.inf:
        raise ParameterError(f"--duration must be > 0 s and finite, got {d.duration:g}")
    if not 0 < d.f_min < d.f_max < math.inf:
        raise ParameterError(
            f"need 0 < --f-min < --f-max, finite (got {d.f_min:g}, {d.f_max:g} Hz)"
        )
    if not 0 < d.amplitude_deg < math.inf:
        raise ParameterError(f"--amplitude must be > 0 deg and finite, got {d.amplitude_deg:g}")
    if d.kind == "multisine" and not 1 <= d.tones <= MAX_TONES:
        raise ParameterError(f"--tones {d.tones}: allowed [1, {MAX_TONES}]")
    nyquist = 0.5 / rig.timing.sample_time
    if d.f_max >= nyquist:
        raise ParameterError(
            f"--f-max {d.f_max:g} Hz is at or above the controller's Nyquist frequency "
            f"{nyquist:g} Hz (timing.sample_time = {rig.timing.sample_time:g} s of the rig): "
            "the sampled reference would alias"
        )
    if d.duration * d.f_min < 1.0:
        raise ParameterError(
            f"--duration {d.duration:g} s holds less than one period of --f-min "
            f"{d.f_min:g} Hz; raise one of them"
        )
    rng = np.random.default_rng(d.seed)
    if d.kind == "multisine":
        ref = _multisine(d)
    elif d.kind == "chirp":
        ref = Chirp(
            amplitude_deg=d.amplitude_deg,
            f0_hz=d.f_min,
            f1_hz=d.f_max,
            sweep_s=d.duration,
            offset_deg=d.center_deg,
        )
    else:
        ref = _prbs(d, rng)
    scen = Scenario(
        name=f"excite-{d.kind}",
        description=(
            f"identification experiment ({d.kind}, {d.f_min:g}-{d.f_max:g} Hz, "
            f"±{d.amplitude_deg:g} deg about {d.center_deg:g} deg, seed {d.seed}), "
            "written by ehakit excite"
        ),
        reference=ref,
        load_mass=d.load_mass,
        duration=d.duration,
        eval_window=d.duration,
    )
    check(scen, rig)
    return scen


def _multisine(d: Design) -> Multisine:
    freqs = np.geomspace(d.f_min, d.f_max, d.tones)
    # Whole periods in the record where the record allows it (a periodic excitation).
    freqs = np.maximum(np.round(freqs * d.duration), 1.0) / d.duration
    freqs = np.unique(freqs)
    amps = 1.0 / freqs
    k = np.arange(1, len(freqs) + 1)
    phases = -np.pi * k * (k - 1) / len(freqs)
    t = np.linspace(0.0, min(d.duration, 4.0 / freqs[0]), 20001)
    shape = np.sum(amps[:, None] * np.sin(2 * np.pi * freqs[:, None] * t + phases[:, None]), 0)
    amps = amps * d.amplitude_deg / np.max(np.abs(shape))
    return Multisine(
        frequencies_hz=tuple(float(f) for f in freqs),
        amplitudes_deg=tuple(float(a) for a in amps),
        phases=tuple(float(math.remainder(p, 2 * math.pi)) for p in phases),
        offset_deg=d.center_deg,
        fade_s=min(2.0, 0.1 * d.duration),
    )


def _prbs(d: Design, rng: np.random.Generator) -> SmoothSteps:
    transition = 0.5 / d.f_max
    hold_min = 1.0 / d.f_max
    hold_max = max(hold_min, min(0.5 / d.f_min, 4.0))
    times, levels = [], []
    t, sign = min(1.0, 0.1 * d.duration), 1.0
    while t + transition < d.duration:
        times.append(round(t, 6))
        levels.append(round(sign * d.amplitude_deg * rng.uniform(0.2, 1.0), 6))
        sign = -sign if rng.random() < 0.8 else sign
        t += transition + rng.uniform(hold_min, hold_max)
    return SmoothSteps(
        times_s=tuple(times),
        levels_deg=tuple(levels),
        transition_s=transition,
        offset_deg=d.center_deg,
    )


def check(scen: Scenario, rig: Rig) -> None:
    """Refuse a reference that leaves the rig's travel or asks for more than its speed."""
    lo, hi, speed = limits(rig)
    t = np.arange(0.0, scen.duration, 1e-3)
    r, rd, _ = scen.reference(t)
    r, rd = np.degrees(r), np.degrees(rd)
    if r.min() < lo or r.max() > hi:
        raise ParameterError(
            f"the experiment spans {r.min():.1f}..{r.max():.1f} deg, outside the rig's usable "
            f"travel {lo:.1f}..{hi:.1f} deg ({TRAVEL_MARGIN:.0%} of V01/Da, V02/Da): lower "
            "--amplitude or move --center"
        )
    peak = float(np.max(np.abs(rd)))
    if peak > speed:
        raise ParameterError(
            f"the experiment asks for {peak:.1f} deg/s, above {speed:.1f} deg/s "
            f"({SPEED_SHARE:.0%} of the pump-limited speed pump_speed_max·Dp/Da): lower "
            "--amplitude or --f-max"
        )


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(float(value)) if isinstance(value, float) else str(value)


#: The first line of every file ``excite`` writes (how ``--force`` knows it is ours).
EXCITE_MARKER = "# Identification experiment written by ehakit excite"


def scenario_toml(scen: Scenario) -> str:
    """The scenario file text: ``simulate -s FILE`` and the runtime read it."""
    lines = [
        f"{EXCITE_MARKER}; run it with",
        "#   ehakit simulate -c CONTROLLER -s THIS_FILE --csv log.csv",
        "# or on the rig, then: ehakit identify log.csv --out DIR",
        f"name = {_toml_value(scen.name)}",
        f"description = {_toml_value(scen.description)}",
        f"load_mass = {_toml_value(float(scen.load_mass))}",
        f"duration = {_toml_value(float(scen.duration))}",
        f"eval_window = {_toml_value(float(scen.eval_window))}",
        "",
        "[reference]",
    ]
    for key, value in reference_to_dict(scen.reference).items():
        lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


# -- proposing an experiment ---------------------------------------------------------------

# The designs ``propose`` tries, cheapest first: (kind, duration [s], amplitude scale).
CANDIDATES = tuple(
    (kind, duration, scale)
    for duration in (30.0, 60.0, 120.0, 240.0)
    for scale in (1.0, 2.0)
    for kind in ("multisine", "prbs")
)
# A proposed design must predict intervals this many times narrower than identify's
# limit (×/÷1.2): a real log also holds what the model lacks.
MARGIN = 2.0
PRESSURE_NOISE = 2e4  # [Pa] assumed pressure-sensor noise when the rig file has none


@dataclass(frozen=True)
class Prediction:
    """What a design is expected to determine: each parameter's predicted 95 % factor
    (×/÷) and whether it stays within identify's limit with :data:`MARGIN` to spare."""

    design: Design
    factors: dict[str, float]
    ok: dict[str, bool]

    @property
    def all_ok(self) -> bool:
        return all(self.ok.values())


def predict(d: Design, rig: Rig, params, controller, pressures: bool, seed: int = 0) -> Prediction:
    """Simulate the design under ``controller`` on ``rig`` (its sensor noise and
    quantisation; pressure noise :data:`PRESSURE_NOISE` if ``pressures``), and predict the
    95 % intervals ``identify`` would give from the Gauss-Newton information at the truth
    (segment states from the simulation)."""
    import ehakit as ek
    from ehakit.ident.fit import Fitter, build_problem, noise_floors
    from ehakit.ident.logs import Log
    from ehakit.ident.uncertainty import LN_TOL, Z95, information, inverse

    scen = design(d, rig)
    res = ek.simulate(controller, scen, rig, seed=seed)
    log = Log(
        "prediction", res["t"], res["u"], res["y"],
        res["p1"] if pressures else None, res["p2"] if pressures else None,
    )  # fmt: skip
    run_rig = rig.with_overrides({"plant.mass": d.load_mass})
    prob = build_problem([log], run_rig, params)
    floors = noise_floors(prob)
    prob.sigma = np.array(
        [math.hypot(rig.sensor.noise_std, floors[0]), PRESSURE_NOISE, PRESSURE_NOISE]
    )
    fitter = Fitter(prob)
    ln = np.log([p.start(run_rig) for p in prob.params])
    cols = ("theta", "omega", "p1", "p2", "pump_speed")
    x0 = np.stack([res[c][prob.starts] for c in cols], axis=1)
    st = fitter.evaluate(ln, x0)
    ja, jb = fitter.jacobian(st)
    info, _, _ = information(fitter, ja, jb, st)
    sigma = np.sqrt(np.maximum(np.nan_to_num(np.diag(inverse(info)), nan=np.inf), 0.0))
    names = [p.name for p in prob.params]
    factors = {n: float(math.exp(min(Z95 * s, 700.0))) for n, s in zip(names, sigma, strict=True)}
    ok = {n: bool(Z95 * s * MARGIN <= LN_TOL) for n, s in zip(names, sigma, strict=True)}
    return Prediction(d, factors, ok)


def propose(
    base: Design, rig: Rig, params, controller, pressures: bool, progress=None
) -> tuple[Prediction | None, list[Prediction]]:
    """The cheapest design of :data:`CANDIDATES` no longer than ``base.duration`` (its
    band, centre and load from ``base``) predicted to make every parameter of ``params``
    identifiable, or None; and every prediction made (cheapest first, stopping at the
    first that does)."""
    say = progress or (lambda _t: None)
    tried = []
    for kind, duration, scale in CANDIDATES:
        if duration > base.duration:
            continue
        d = Design(
            kind=kind, duration=duration, amplitude_deg=base.amplitude_deg * scale,
            center_deg=base.center_deg, f_min=max(base.f_min, 2.0 / duration),
            f_max=base.f_max, tones=base.tones, seed=base.seed, load_mass=base.load_mass,
        )  # fmt: skip
        try:
            pred = predict(d, rig, params, controller, pressures, seed=base.seed)
        except ParameterError:
            continue  # beyond the rig's travel or speed
        tried.append(pred)
        say(
            f"  {kind} {duration:g} s ±{d.amplitude_deg:g} deg: "
            + ", ".join(f"{n} ×/÷{f:.3g}" for n, f in pred.factors.items())
        )
        if pred.all_ok:
            return pred, tried
    return None, tried
