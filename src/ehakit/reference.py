"""Reference trajectories x1d(t) with analytic rate and acceleration."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehakit._jit import njit
from ehakit.params.spec import spec, validate

AMP, OMEGA, PHASE, OFFSET = range(4)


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
    """Angle, rate and acceleration of the packed sine ``v`` at time ``t``."""
    arg = v[OMEGA] * t + v[PHASE]
    s = np.sin(arg)
    return (
        v[AMP] * s + v[OFFSET],
        v[AMP] * v[OMEGA] * np.cos(arg),
        -v[AMP] * v[OMEGA] * v[OMEGA] * s,
    )
