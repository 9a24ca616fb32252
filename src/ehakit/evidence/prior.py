"""The prior over the paper's rig: which truth values are uncertain, within what ranges.

The prior is uniform on a unit cube ``z in [0, 1)^d``, one coordinate per parameter:

- a continuous parameter is a :class:`ehakit.calibration.space.Parameter` (log or linear
  map of its coordinate onto ``[lo, hi]``, each range argued in its ``reason``); leakage
  and friction are the calibration catalogue's own (``CATALOGUE``);
- a discrete one (:class:`Choice`) reads its coordinate by floor into one of its values
  (``floor(z n)``): the computation delay in whole samples, and the unit reading of each
  baseline's gains (``reading.pid``: the paper does not state the units).

Everything else is the ``table1`` preset: Table 1 taken literally, so the controllers'
design model (also Table 1) is the truth wherever the prior says nothing.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ehakit.calibration.space import CATALOGUE, Parameter
from ehakit.control.base import GAIN_UNITS
from ehakit.evidence.ensemble import READING

#: The preset every prior rig starts from.
BASE = "table1"
#: Table 1's pump displacement [m³/rad].
TABLE1_DP = 0.1544e-7


@dataclass(frozen=True)
class Choice:
    """A discrete parameter: ``key`` takes one of ``values``, each equally likely a priori."""

    key: str
    values: tuple
    unit: str
    reason: str

    def __post_init__(self) -> None:
        if len(self.values) < 2 or len(set(self.values)) != len(self.values):
            raise ValueError(f"{self.key}: a choice needs two or more distinct values")

    def from_unit(self, z: float):
        """The value whose bin ``[i/n, (i+1)/n)`` holds ``z`` (clipped to the cube)."""
        n = len(self.values)
        return self.values[min(max(math.floor(float(z) * n), 0), n - 1)]

    def to_unit(self, value) -> float:
        """The centre of ``value``'s bin."""
        return (self.values.index(value) + 0.5) / len(self.values)

    def to_dict(self) -> dict:
        """Plain data for reports."""
        return {"key": self.key, "values": list(self.values), "unit": self.unit,
                "reason": self.reason}  # fmt: skip


def _reading(controller: str, why: str) -> Choice:
    return Choice(READING + controller, tuple(GAIN_UNITS), "-", why)


#: Every uncertain value of the paper's rig, in sampler order.
PRIOR: tuple[Parameter | Choice, ...] = (
    CATALOGUE["plant.Ct"],
    Parameter(
        "plant.Dp",
        0.5 * TABLE1_DP,
        2.0 * TABLE1_DP,
        "m³/rad",
        "pump displacement, log within a factor 2 of Table 1's identified 0.097 cm³/rev: "
        "volumetric efficiency and the identification's error",
        TABLE1_DP,
        log=True,
    ),
    CATALOGUE["plant.Ba"],
    CATALOGUE["plant.Af"],
    Parameter(
        "plant.driver_deadband",
        0.0,
        60.0,
        "rad/s",
        "MD03 analog input: 2.7 % deadband around centre, 54 rad/s of the 2000 rad/s scale; "
        "0 if commanded over I²C",
        0.0,
    ),
    Parameter(
        "plant.air_fraction",
        1e-5,
        1e-2,
        "-",
        "entrained free air at tank pressure, log over 0.001 % (no air) to 1 % (a vented "
        "power pack that foams)",
        1e-5,
        log=True,
    ),
    Parameter(
        "plant.motor_time_constant",
        1e-4,
        0.03,
        "s",
        "DC motor and pump under open-loop voltage, log: 0.1 ms (one RK4 substep: ideal) to "
        "30 ms (mechanical time constant of a small 24 V motor)",
        1e-4,
        log=True,
    ),
    Parameter(
        "plant.pocv_speed_open",
        3.0,
        60.0,
        "rad/s",
        "V1/V2 fully open at this pump speed (crack at 2 rad/s), log: pilot pressure builds "
        "within 3-60 rad/s of pump speed",
        10.0,
        log=True,
    ),
    Parameter(
        "sensor.noise_std",
        1e-5,
        3e-3,
        "rad",
        "white noise on the angle, log: 0.03 counts (none) to 10 counts of the 20000-count "
        "encoder (electrical noise, coupling backlash)",
        1e-5,
        log=True,
    ),
    Choice(
        "sensor.delay_samples",
        (0, 1, 2, 3),
        "samples",
        "computation and I²C transfer between reading the encoder and the driver acting: "
        "0-3 ms at 1 kHz",
    ),
    _reading("pid", "PID's gains: error in rad or deg, command in rad/s or rpm (not stated)"),
    _reading("pidvff", "PIDVFF's gains, read on their own (the paper reuses PID's numbers)"),
    _reading("stw", "STW's gains, read on their own (a different law, maybe other units)"),
)


class Prior:
    """A uniform prior on the unit cube over ``parameters`` (default :data:`PRIOR`)."""

    def __init__(self, parameters: Iterable[Parameter | Choice] | None = None):
        self.parameters = tuple(PRIOR if parameters is None else parameters)
        keys = [p.key for p in self.parameters]
        if not keys or len(set(keys)) != len(keys):
            raise ValueError(f"a prior needs distinct parameters, got {keys}")

    @classmethod
    def subset(cls, keys: Sequence[str]) -> Prior:
        """The default prior restricted to ``keys`` (the others stay at the base rig)."""
        known = {p.key: p for p in PRIOR}
        unknown = [k for k in keys if k not in known]
        if unknown:
            raise KeyError(f"unknown prior parameter {unknown[0]!r}; known: {', '.join(known)}")
        return cls(known[k] for k in keys)

    def __len__(self) -> int:
        return len(self.parameters)

    @property
    def keys(self) -> tuple[str, ...]:
        """Parameter keys, in coordinate order."""
        return tuple(p.key for p in self.parameters)

    def inside(self, z: np.ndarray) -> np.ndarray:
        """Which rows of ``z`` (n, d) lie in the unit cube (where the prior density is 1)."""
        z = np.atleast_2d(z)
        return np.all((z >= 0.0) & (z < 1.0), axis=1)

    def log_prior(self, z: np.ndarray) -> np.ndarray:
        """0 inside the cube, -inf outside, per row."""
        return np.where(self.inside(z), 0.0, -np.inf)

    def decode(self, z: Sequence[float]) -> tuple[dict[str, float], dict[str, str]]:
        """``(rig overrides, readings)`` at one point of the cube."""
        if len(z) != len(self.parameters):
            raise ValueError(f"expected {len(self.parameters)} coordinates, got {len(z)}")
        overrides: dict[str, float] = {}
        readings: dict[str, str] = {}
        for p, zi in zip(self.parameters, z, strict=True):
            value = p.from_unit(zi)
            if p.key.startswith(READING):
                readings[p.key[len(READING) :]] = value
            else:
                overrides[p.key] = value
        return overrides, readings

    def encode(self, overrides: Mapping[str, float], readings: Mapping[str, str]) -> np.ndarray:
        """Cube coordinates of a rig (a reading or value at a bin's centre)."""
        out = []
        for p in self.parameters:
            if p.key.startswith(READING):
                out.append(p.to_unit(readings[p.key[len(READING) :]]))
            else:
                out.append(p.to_unit(overrides[p.key]))
        return np.array(out)

    def draw(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` points drawn from the prior, shape (n, d)."""
        return rng.random((n, len(self.parameters)))

    def to_list(self) -> list[dict]:
        """Plain data of every parameter (docs, reports)."""
        return [p.to_dict() for p in self.parameters]


__all__ = ["BASE", "PRIOR", "Choice", "Prior"]
