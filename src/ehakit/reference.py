"""Reference trajectories x1d(t) with analytic rate and acceleration.

:class:`Sine` is the paper's reference. :class:`Multisine`, :class:`Chirp` and
:class:`SmoothSteps` (a smoothed random binary sequence) are identification experiments
(written by ``ehakit excite``). All pack into one float64 vector that the compiled
:func:`reference_at` reads: a sine packs its 4 numbers exactly as before; the other kinds
append a fade-in time and a list of components after a zero-amplitude sine slot that
carries their offset.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ehakit._jit import njit
from ehakit.params.spec import spec, validate

AMP, OMEGA, PHASE, OFFSET = range(4)
# Layout after the sine slot (kinds other than Sine): fade-in time [s], component count,
# then COMP_WIDTH numbers per component: [type, a, b, c, d].
FADE, N_COMP = 4, 5
COMP0 = 6
COMP_WIDTH = 5
# Component types: a sin(b t + c); a sin(c + b t + d t²/2) (linear chirp); a S((t - b)/c)
# with S the quintic smooth step from 0 to 1.
C_SINE, C_CHIRP, C_STEP = 1.0, 2.0, 3.0


@dataclass(frozen=True)
class Sine:
    """x1d(t) = amplitude sin(2π f t + phase) + offset; angles in degrees at this edge."""

    amplitude_deg: float = spec(30.0, 0, 360, "deg", "amplitude")
    frequency_hz: float = spec(0.05, 0, 1e3, "Hz", "frequency")
    phase: float = spec(-math.pi / 2, -2 * math.pi, 2 * math.pi, "rad", "phase at t = 0")
    offset_deg: float = spec(35.0, -360, 360, "deg", "offset")

    def __post_init__(self) -> None:
        validate(self, "scenario.reference.")

    @property
    def period(self) -> float:
        """Period [s] (inf for a constant reference)."""
        return math.inf if self.frequency_hz == 0 else 1.0 / self.frequency_hz

    def top_frequency(self, duration: float) -> tuple[float, str]:
        """The highest frequency [Hz] the reference holds over ``duration`` [s], and the
        field that sets it (for the pre-run Nyquist check)."""
        return self.frequency_hz, f"scenario.reference.frequency_hz = {self.frequency_hz:g} Hz"

    def pack(self) -> np.ndarray:
        """Packed vector [amplitude rad, angular frequency rad/s, phase rad, offset rad]."""
        return np.array(
            [
                math.radians(self.amplitude_deg),
                2 * math.pi * self.frequency_hz,
                self.phase,
                math.radians(self.offset_deg),
            ]
        )

    def __call__(self, t: np.ndarray | float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(angle, rate, acceleration) at times ``t`` [s] in [rad, rad/s, rad/s²]."""
        v = self.pack()
        return reference_at(v, np.asarray(t, dtype=float))


@njit
def reference_at(v, t):
    """Angle, rate and acceleration of the packed reference ``v`` at time ``t`` [s].

    ``t`` may be a float or an array. A 4-number ``v`` is a :class:`Sine` (the arithmetic
    of the paper's reference, unchanged); a longer one adds its components.
    """
    arg = v[OMEGA] * t + v[PHASE]
    s = np.sin(arg)
    r = v[AMP] * s + v[OFFSET]
    rd = v[AMP] * v[OMEGA] * np.cos(arg)
    rdd = -v[AMP] * v[OMEGA] * v[OMEGA] * s
    if v.shape[0] <= COMP0:
        return r, rd, rdd
    m, md, mdd = _components(v, t)
    fade = v[FADE]
    if fade > 0.0:
        # r = offset + W(t) m(t), W the quintic smooth step over [0, fade].
        w, wd, wdd = _smooth_step(t * (1.0 / fade))
        wd = wd / fade
        wdd = wdd / (fade * fade)
        return r + w * m, rd + wd * m + w * md, rdd + wdd * m + 2.0 * wd * md + w * mdd
    return r + m, rd + md, rdd + mdd


@njit
def _smooth_step(s):
    """Quintic smooth step S(s) = 10s³ - 15s⁴ + 6s⁵ on [0, 1] (0 before, 1 after), S', S''."""
    c = np.minimum(np.maximum(s, 0.0), 1.0)
    inside = (s > 0.0) * (s < 1.0)
    c2 = c * c
    value = c2 * c * (10.0 - 15.0 * c + 6.0 * c2)
    slope = 30.0 * c2 * (1.0 - c) * (1.0 - c) * inside
    curve = 60.0 * c * (1.0 - c) * (1.0 - 2.0 * c) * inside
    return value, slope, curve


@njit
def _components(v, t):
    """Sum of the packed components: value, first and second time derivative."""
    m = 0.0 * t
    md = 0.0 * t
    mdd = 0.0 * t
    for i in range(int(v[N_COMP])):
        j = COMP0 + COMP_WIDTH * i
        kind, a, b, c, d = v[j], v[j + 1], v[j + 2], v[j + 3], v[j + 4]
        if kind == C_SINE:
            arg = b * t + c
            sn = np.sin(arg)
            m = m + a * sn
            md = md + a * b * np.cos(arg)
            mdd = mdd - a * b * b * sn
        elif kind == C_CHIRP:
            arg = c + b * t + 0.5 * d * t * t
            rate = b + d * t
            sn = np.sin(arg)
            cs = np.cos(arg)
            m = m + a * sn
            md = md + a * rate * cs
            mdd = mdd + a * (d * cs - rate * rate * sn)
        elif kind == C_STEP:
            val, slope, curve = _smooth_step((t - b) * (1.0 / c))
            m = m + a * val
            md = md + a * slope / c
            mdd = mdd + a * curve / (c * c)
    return m, md, mdd


def _numbers(obj, name: str, lo: float, hi: float, unit: str) -> tuple[float, ...]:
    """Check a list field: finite numbers in [lo, hi]; returns it as a tuple of floats."""
    from ehakit.params.spec import ParameterError

    values = getattr(obj, name)
    if isinstance(values, (int, float)) or not hasattr(values, "__iter__"):
        raise ParameterError(f"scenario.reference.{name} must be a list of numbers")
    out = []
    for i, x in enumerate(values):
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ParameterError(f"scenario.reference.{name}[{i}] = {x!r} is not a finite number")
        if not lo <= x <= hi:
            raise ParameterError(
                f"scenario.reference.{name}[{i}] = {x:g} is out of range; allowed "
                f"[{lo:g}, {hi:g}] {unit}"
            )
        out.append(float(x))
    return tuple(out)


def _packed(offset_deg: float, fade_s: float, rows: Sequence[tuple[float, ...]]) -> np.ndarray:
    head = [0.0, 0.0, 0.0, math.radians(offset_deg), fade_s, float(len(rows))]
    return np.array(head + [x for row in rows for x in row], dtype=np.float64)


def _evaluate(self, t):
    return reference_at(self.pack(), np.asarray(t, dtype=float))


@dataclass(frozen=True)
class Multisine:
    """x1d(t) = offset + W(t) Σ a_i sin(2π f_i t + φ_i); W fades in over ``fade_s``.

    The components are listed explicitly, so a scenario file runs the same reference
    everywhere; ``ehakit excite`` designs them (Schroeder phases, low crest factor).
    """

    kind = "multisine"
    frequencies_hz: tuple = (0.1, 0.3, 0.7)
    amplitudes_deg: tuple = (10.0, 5.0, 2.0)
    phases: tuple = (0.0, 0.0, 0.0)
    offset_deg: float = spec(35.0, -360, 360, "deg", "offset")
    fade_s: float = spec(2.0, 0, 1e4, "s", "fade-in time (starts at rest on the offset)")

    def __post_init__(self) -> None:
        validate(self, "scenario.reference.")
        from ehakit.params.spec import ParameterError

        lists = {
            "frequencies_hz": _numbers(self, "frequencies_hz", 0, 1e3, "Hz"),
            "amplitudes_deg": _numbers(self, "amplitudes_deg", -360, 360, "deg"),
            "phases": _numbers(self, "phases", -1e3, 1e3, "rad"),
        }
        sizes = {len(v) for v in lists.values()}
        if len(sizes) != 1:
            raise ParameterError(
                "scenario.reference: frequencies_hz, amplitudes_deg and phases must have the "
                f"same length (got {', '.join(str(len(v)) for v in lists.values())})"
            )
        for name, value in lists.items():
            object.__setattr__(self, name, value)

    @property
    def period(self) -> float:
        """No single period: inf."""
        return math.inf

    def top_frequency(self, duration: float) -> tuple[float, str]:
        """Its highest tone [Hz] (of non-zero amplitude) and the field (see :class:`Sine`)."""
        tones = [(f, i) for i, (f, a) in enumerate(zip(self.frequencies_hz, self.amplitudes_deg,
                                                       strict=True)) if a != 0]  # fmt: skip
        f, i = max(tones, default=(0.0, 0))
        return f, f"scenario.reference.frequencies_hz[{i}] = {f:g} Hz"

    def pack(self) -> np.ndarray:
        """Packed vector read by :func:`reference_at`."""
        rows = [
            (C_SINE, math.radians(a), 2 * math.pi * f, ph, 0.0)
            for f, a, ph in zip(self.frequencies_hz, self.amplitudes_deg, self.phases, strict=True)
        ]
        return _packed(self.offset_deg, self.fade_s, rows)

    __call__ = _evaluate


@dataclass(frozen=True)
class Chirp:
    """x1d(t) = offset + amplitude sin(phase + 2π(f0 t + (f1 - f0) t²/(2 sweep))).

    A linear frequency sweep from ``f0_hz`` at t = 0 to ``f1_hz`` at t = ``sweep_s``;
    phase -π/2 starts it at rest at offset - amplitude.
    """

    kind = "chirp"
    amplitude_deg: float = spec(10.0, 0, 360, "deg", "amplitude")
    f0_hz: float = spec(0.05, 0, 1e3, "Hz", "start frequency")
    f1_hz: float = spec(2.0, 0, 1e3, "Hz", "frequency at the end of the sweep")
    sweep_s: float = spec(60.0, 0, 1e5, "s", "sweep time", lo_open=True)
    phase: float = spec(-math.pi / 2, -2 * math.pi, 2 * math.pi, "rad", "phase at t = 0")
    offset_deg: float = spec(35.0, -360, 360, "deg", "offset")

    def __post_init__(self) -> None:
        validate(self, "scenario.reference.")

    @property
    def period(self) -> float:
        """No single period: inf."""
        return math.inf

    def top_frequency(self, duration: float) -> tuple[float, str]:
        """The highest instantaneous frequency [Hz] reached within ``duration`` [s] (the
        sweep goes on past ``sweep_s`` at the same rate) and the fields (see :class:`Sine`)."""
        end = self.f0_hz + (self.f1_hz - self.f0_hz) * duration / self.sweep_s
        f = max(self.f0_hz, end, 0.0)
        return f, (
            f"the chirp's frequency (scenario.reference.f0_hz = {self.f0_hz:g}, f1_hz = "
            f"{self.f1_hz:g} Hz over sweep_s = {self.sweep_s:g} s) reaches {f:g} Hz by "
            f"t = {duration:g} s"
        )

    def pack(self) -> np.ndarray:
        """Packed vector read by :func:`reference_at`."""
        w0 = 2 * math.pi * self.f0_hz
        rate = 2 * math.pi * (self.f1_hz - self.f0_hz) / self.sweep_s
        row = (C_CHIRP, math.radians(self.amplitude_deg), w0, self.phase, rate)
        return _packed(self.offset_deg, 0.0, [row])

    __call__ = _evaluate


@dataclass(frozen=True)
class SmoothSteps:
    """Steps between levels at given times, each a quintic smooth step of ``transition_s``.

    x1d = offset + Σ (level_i - level_{i-1}) S((t - t_i)/transition), level_{-1} = 0: a
    smoothed random binary (or multilevel) sequence, the ``prbs`` kind of ``ehakit excite``.
    """

    kind = "prbs"
    times_s: tuple = (1.0, 3.0)
    levels_deg: tuple = (10.0, -10.0)
    transition_s: float = spec(0.2, 0, 1e3, "s", "duration of each smoothed step", lo_open=True)
    offset_deg: float = spec(35.0, -360, 360, "deg", "offset (the level before the first step)")

    def __post_init__(self) -> None:
        validate(self, "scenario.reference.")
        from ehakit.params.spec import ParameterError

        times = _numbers(self, "times_s", 0, 1e5, "s")
        levels = _numbers(self, "levels_deg", -360, 360, "deg")
        if len(times) != len(levels):
            raise ParameterError(
                f"scenario.reference: times_s and levels_deg must have the same length "
                f"(got {len(times)} and {len(levels)})"
            )
        for i in range(1, len(times)):
            if times[i] < times[i - 1] + self.transition_s:
                raise ParameterError(
                    f"scenario.reference.times_s[{i}] = {times[i]:g} s starts before step "
                    f"{i - 1} has ended (times must be >= transition_s = {self.transition_s:g} "
                    "s apart)"
                )
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "levels_deg", levels)

    @property
    def period(self) -> float:
        """No single period: inf."""
        return math.inf

    def top_frequency(self, duration: float) -> tuple[float, str]:
        """1/(2 transition_s) [Hz]: the frequency of the half cosine a quintic step of that
        length resembles (``ehakit excite`` sets transition = 0.5/f_max), and the field."""
        f = 0.5 / self.transition_s
        return f, (
            f"scenario.reference.transition_s = {self.transition_s:g} s (a step that fast "
            f"holds frequencies up to about 1/(2 transition_s) = {f:g} Hz)"
        )

    def pack(self) -> np.ndarray:
        """Packed vector read by :func:`reference_at`."""
        rows, last = [], 0.0
        for t0, level in zip(self.times_s, self.levels_deg, strict=True):
            rows.append((C_STEP, math.radians(level - last), t0, self.transition_s, 0.0))
            last = level
        return _packed(self.offset_deg, 0.0, rows)

    __call__ = _evaluate


REFERENCE_KINDS = {"sine": Sine, "multisine": Multisine, "chirp": Chirp, "prbs": SmoothSteps}
Reference = Sine | Multisine | Chirp | SmoothSteps


def reference_to_dict(ref: Reference) -> dict:
    """TOML/JSON form of a reference: its fields, plus ``kind`` unless it is a sine."""
    import dataclasses

    out = {f.name: getattr(ref, f.name) for f in dataclasses.fields(ref)}
    out = {k: list(v) if isinstance(v, tuple) else v for k, v in out.items()}
    return out if isinstance(ref, Sine) else {"kind": ref.kind, **out}
