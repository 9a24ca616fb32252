"""The calibration's parameter space: which truth-plant values are fitted, within what bounds.

Every candidate parameter is a :class:`Parameter`: a rig key (``plant.Dp``), physical
bounds with the reason for them, a log or linear scale, and the starting value (the paper's
Table 1 where Table 1 has one, else the default rig). The optimiser works in the unit cube
``z in [0, 1]^n``; :class:`ParameterSpace` maps it to physical values and back.

The unit reading of the baseline gains (``gain_units``) is a discrete choice and is not part
of the continuous space; the posterior calibration samples it (:mod:`ehakit.evidence.prior`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

import numpy as np

from ehakit.params.rig import Rig

# Table 1's pump displacement [m³/rad]; 1 cm³/rev = 1e-6 / (2 pi) m³/rad.
CC_PER_REV = 1e-6 / (2.0 * math.pi)


@dataclass(frozen=True)
class Parameter:
    """One fitted truth-plant value.

    Attributes
    ----------
    key : str
        Rig override key, e.g. ``"plant.Dp"``.
    lo, hi : float
        Physical bounds, in ``unit``.
    unit : str
        SI unit of the value.
    reason : str
        Why the bounds are physically plausible.
    start : float
        Starting value of the search (Table 1 where it has one).
    log : bool
        Search on a logarithmic scale (for values spanning decades); needs ``lo > 0``.
    """

    key: str
    lo: float
    hi: float
    unit: str
    reason: str
    start: float
    log: bool = False

    def __post_init__(self) -> None:
        if not self.lo < self.hi:
            raise ValueError(f"{self.key}: lower bound {self.lo:g} must be below {self.hi:g}")
        if self.log and self.lo <= 0:
            raise ValueError(f"{self.key}: a log-scaled parameter needs lo > 0")
        if not self.lo <= self.start <= self.hi:
            raise ValueError(f"{self.key}: start {self.start:g} outside [{self.lo:g}, {self.hi:g}]")

    @property
    def name(self) -> str:
        """The field name without its section (``Dp``)."""
        return self.key.partition(".")[2]

    def from_unit(self, z: float) -> float:
        """Physical value at unit coordinate ``z`` (clipped to [0, 1])."""
        z = min(max(float(z), 0.0), 1.0)
        if self.log:
            return math.exp(math.log(self.lo) + z * (math.log(self.hi) - math.log(self.lo)))
        return self.lo + z * (self.hi - self.lo)

    def to_unit(self, value: float) -> float:
        """Unit coordinate of the physical ``value`` (not clipped)."""
        if self.log:
            return (math.log(value) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (value - self.lo) / (self.hi - self.lo)

    def to_dict(self) -> dict:
        """Plain data for JSON and TOML."""
        return {
            "key": self.key,
            "lo": self.lo,
            "hi": self.hi,
            "unit": self.unit,
            "log": self.log,
            "start": self.start,
            "reason": self.reason,
        }


CATALOGUE: dict[str, Parameter] = {
    p.key: p
    for p in (
        Parameter(
            "plant.Dp",
            0.05 * CC_PER_REV,
            1.0 * CC_PER_REV,
            "m³/rad",
            "effective displacement of the small DC-motor pump, volumetric loss included: "
            "micro gear/piston pumps of compact EHAs span about 0.05-1 cm³/rev; Table 1's "
            "identified 0.097 cm³/rev lies inside",
            0.1544e-7,
            log=True,
        ),
        Parameter(
            "plant.Ct",
            1e-14,
            1e-11,
            "m³/(s·Pa)",
            "total internal leakage: from a well-sealed vane actuator (1e-14: 0.02 cm³/s at "
            "2 MPa) to 2.3x Table 1's identified 4.27e-12",
            4.267e-12,
            log=True,
        ),
        Parameter(
            "plant.pump_leak_share",
            0.0,
            1.0,
            "-",
            "where the leakage sits is unknown: all across the vanes (0) to all inside the pump "
            "(1, blocked when the pilot-operated checks close)",
            0.5,
        ),
        Parameter(
            "plant.Af",
            2.0,
            30.0,
            "N·m",
            "Coulomb friction of the vane seals: 0.34-5.1 MPa of friction pressure over Da; "
            "Table 1 identifies 10 N·m",
            10.0,
            log=True,
        ),
        Parameter(
            "plant.Ba",
            1.0,
            50.0,
            "N·m·s/rad",
            "viscous friction of seals and bearings: 0.1x-5x Table 1's 10 N·m·s/rad",
            10.0,
            log=True,
        ),
        Parameter(
            "plant.tau1",
            30.0,
            1000.0,
            "s/rad",
            "Sf fast term: friction builds within 1-33 mrad/s of sticking; kept above tau2's "
            "upper bound so Sf >= 0 (friction never feeds energy in)",
            100.0,
            log=True,
        ),
        Parameter(
            "plant.tau2",
            0.5,
            25.0,
            "s/rad",
            "Sf slow term (Stribeck decay): friction falls off over 0.04-2 rad/s; Table 1 uses 5",
            5.0,
            log=True,
        ),
        Parameter(
            "plant.beta",
            0.5e9,
            1.8e9,
            "Pa",
            "effective bulk modulus of oil plus hoses and housing: mineral oil 1.4-1.8 GPa, "
            "compliant lines bring a compact unit down to about 0.5 GPa",
            1.5e9,
        ),
        Parameter(
            "plant.air_fraction",
            0.0,
            0.01,
            "-",
            "entrained free air at tank pressure in a vented power pack: 0-1 % by volume",
            0.002,
        ),
        Parameter(
            "plant.motor_time_constant",
            0.0,
            0.05,
            "s",
            "first-order lag of a 24 V DC motor driving the pump under open-loop voltage: "
            "0 (ideal) to 50 ms mechanical time constant",
            0.0,
        ),
        Parameter(
            "plant.pump_accel_max",
            2e3,
            1e5,
            "rad/s²",
            "pump slew limit: stall torque over rotor plus pump inertia of a small DC motor, "
            "about 0.2-1 N·m over 1e-5-1e-4 kg·m²",
            1e5,
            log=True,
        ),
        Parameter(
            "plant.driver_deadband",
            0.0,
            20.0,
            "rad/s",
            "MD03's 2.7 % analog deadband around centre: about 11 rad/s of a 400 rad/s "
            "full scale; 0-20 rad/s allowed",
            0.0,
        ),
        Parameter(
            "plant.pump_speed_max",
            100.0,
            420.0,
            "rad/s",
            "top speed of the 24 V DC motor driving the pump directly: about 950-4000 rpm",
            419.0,
        ),
        Parameter(
            "plant.pulley_radius",
            0.02,
            0.10,
            "m",
            "pulley of a bench rig carrying a 1-21 kg mass: 20-100 mm (not in the paper)",
            0.05,
        ),
    )
}
"""Every plant parameter the calibration can fit, by key, with its bounds, scale and reason."""

# Fitted by default: every candidate the light-load baseline tables respond to. Pulley radius
# and pump slew barely move the 1 kg runs (see the sensitivity table), so fitting them would
# let the noise of the fit decide the hold-out and the prediction; they stay at the fixed
# values below and appear in the sensitivity table instead.
DEFAULT_FIT = (
    "plant.Dp",
    "plant.Ct",
    "plant.pump_leak_share",
    "plant.Af",
    "plant.Ba",
    "plant.tau1",
    "plant.tau2",
    "plant.beta",
    "plant.air_fraction",
    "plant.motor_time_constant",
    "plant.driver_deadband",
    "plant.pump_speed_max",
)
"""The keys fitted by default (the comment above gives why the others are fixed)."""

# Values of the twin that are not fitted by default, with the reason for each; they override
# the base rig (a key that is fitted is dropped from here).
FIXED: dict[str, tuple[float, str]] = {
    "plant.pump_accel_max": (1e5, "not binding: stands in for a strong motor, see sensitivity"),
    "plant.pulley_radius": (0.05, "50 mm bench pulley; not identifiable from 1 kg runs"),
    "plant.pump_speed_max": (419.0, "4000 rpm: the top speed of a small 24 V DC-motor pump"),
    "plant.beta": (1.5e9, "Table 1"),
}
"""Values of the twin that are not fitted by default, with the reason for each:
``{key: (value, reason)}``."""


class ParameterSpace:
    """An ordered set of :class:`Parameter` with maps between the unit cube and values."""

    def __init__(self, params: Iterable[Parameter | str]):
        self.params: tuple[Parameter, ...] = tuple(
            CATALOGUE[p] if isinstance(p, str) else p for p in params
        )
        if not self.params:
            raise ValueError("a parameter space needs at least one parameter")
        keys = [p.key for p in self.params]
        if len(set(keys)) != len(keys):
            raise ValueError(f"duplicate parameters in {keys}")

    @classmethod
    def default(cls) -> ParameterSpace:
        """The space fitted by ``ehakit calibrate`` unless told otherwise."""
        return cls(DEFAULT_FIT)

    def __len__(self) -> int:
        return len(self.params)

    @property
    def keys(self) -> tuple[str, ...]:
        """Rig keys in order."""
        return tuple(p.key for p in self.params)

    def decode(self, z: Iterable[float]) -> dict[str, float]:
        """Physical values ``{key: value}`` at unit coordinates ``z``."""
        z = list(z)
        if len(z) != len(self.params):
            raise ValueError(f"expected {len(self.params)} coordinates, got {len(z)}")
        return {p.key: p.from_unit(zi) for p, zi in zip(self.params, z, strict=True)}

    def encode(self, values: Mapping[str, float]) -> np.ndarray:
        """Unit coordinates of ``{key: value}`` (every key of the space must be present)."""
        return np.array([p.to_unit(values[p.key]) for p in self.params])

    def start(self) -> np.ndarray:
        """Unit coordinates of the starting values."""
        return self.encode({p.key: p.start for p in self.params})

    def apply(self, rig: Rig, values: Mapping[str, float]) -> Rig:
        """The rig with ``values`` applied (validated by the rig's own ranges)."""
        return rig.with_overrides(dict(values))

    def to_list(self) -> list[dict]:
        """Plain data of every parameter, for reports."""
        return [p.to_dict() for p in self.params]
