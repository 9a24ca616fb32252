"""The parameters ``ehakit identify`` can estimate, with bounds, scan ranges and scale.

All are searched on a log scale (``ln value``): they are positive, span decades between
rigs, and a relative error is what matters (an interval ``exp(ln v ± 1.96 σ)`` stays
positive). Bounds are physical plausibility limits, wider than the calibration's (this is
a user's rig, not the paper's); a value that ends at a bound is reported as not
identifiable. A zero in the base rig (ideal motor, no deadband, no delay) cannot start a
log-scale search, so those start from ``start_if_zero``.

``scan`` is how far from the base value the global stage looks: ``None`` spans the whole
bounds (decades: leakage, air, motor lag, deadband, delay, which differ by orders of
magnitude between rigs), a factor ``f`` spans base ×/÷ f (values a data sheet or a
drawing gives to within that: pump displacement, inertia, oil stiffness).

Most parameters are fields of the truth plant (``plant.<name>``). The three ``effect``
parameters (motor lag, deadband, actuation delay) describe something a rig may simply not
have; ``identify`` counts one as determined only if the log is explained worse without
it. ``actuation_delay`` is a property of the *log*: how long after a sample's deadline
its command took effect (:mod:`ehakit.ident.replay`). Its default comes from the log
(``send_ms`` of ``ehakit run``; 0 for other logs); it is reported, never written to the
identified rig (the simulator applies each command at its sample).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from ehakit.params.rig import PlantParams, Rig
from ehakit.params.spec import ParameterError

PLANT, LOG = "plant", "log"


@dataclass(frozen=True)
class IdentParam:
    """One identifiable value on a log scale within [lo, hi] (``where``: plant or log)."""

    name: str
    lo: float
    hi: float
    unit: str
    meaning: str
    start_if_zero: float = 0.0
    scan: float | None = None
    where: str = PLANT
    effect: bool = False  # an effect a rig may lack: determined only if the log needs it

    def base(self, rig: Rig, log_default: float = 0.0) -> float:
        """The base value: the rig's plant field, or the logs' own for a log parameter."""
        return log_default if self.where == LOG else float(getattr(rig.plant, self.name))

    def start(self, rig: Rig, log_default: float = 0.0) -> float:
        """Starting value: the base value moved inside the bounds (zero: start_if_zero)."""
        value = self.base(rig, log_default)
        if value <= 0.0:
            value = self.start_if_zero
        return min(max(value, self.lo * 1.0001), self.hi / 1.0001)

    def ln_bounds(self) -> tuple[float, float]:
        """Bounds of ln(value)."""
        return math.log(self.lo), math.log(self.hi)

    def ln_scan(self, start: float) -> tuple[float, float]:
        """The global stage's range of ln(value) around ``start``, inside the bounds."""
        lo, hi = self.ln_bounds()
        if self.scan is None:
            return lo, hi
        c, w = math.log(start), math.log(self.scan)
        return max(lo, c - w), min(hi, c + w)

    def within(self, sample_time: float) -> IdentParam:
        """This parameter with its bounds valid for logs of ``sample_time`` [s] (a delay
        within the sample must stay below it)."""
        if self.name == "actuation_delay":
            return dataclasses.replace(self, hi=min(self.hi, 0.999 * sample_time))
        return self


CATALOGUE: dict[str, IdentParam] = {
    p.name: p
    for p in (
        IdentParam("Ct", 1e-15, 1e-10, "m³/(s·Pa)", "total internal leakage"),
        IdentParam("Ba", 0.05, 500.0, "N·m·s/rad", "viscous friction", scan=10.0),
        IdentParam("Af", 0.05, 500.0, "N·m", "Coulomb/Stribeck friction magnitude", scan=10.0),
        IdentParam("tau1", 2.0, 1e4, "s/rad", "friction shape, fast tanh", scan=10.0),
        IdentParam("tau2", 0.05, 200.0, "s/rad", "Stribeck hump width (slow tanh)", scan=10.0),
        IdentParam("beta", 1e8, 5e9, "Pa", "bulk modulus of the air-free oil", scan=3.0),
        IdentParam(
            "air_fraction", 1e-5, 0.1, "-", "entrained air at tank pressure", start_if_zero=1e-3
        ),
        IdentParam("Dp", 1e-10, 1e-5, "m³/rad", "pump displacement", scan=2.0),
        IdentParam(
            "motor_time_constant",
            2e-4,
            0.2,
            "s",
            "first-order motor lag",
            start_if_zero=2e-3,
            effect=True,
        ),
        IdentParam(
            "driver_deadband",
            1e-2,
            500.0,
            "rad/s",
            "driver deadband",
            start_if_zero=1.0,
            effect=True,
        ),
        IdentParam("Ja", 1e-3, 100.0, "kg·m²", "actuator inertia (without the load)", scan=4.0),
        IdentParam(
            "actuation_delay",
            1e-6,
            1e-2,
            "s",
            "time from a sample's deadline to its command taking effect (of the log)",
            start_if_zero=2e-4,
            where=LOG,
            effect=True,
        ),
    )
}

# The paper leaves these uncertain: leakage, viscous and Stribeck friction, entrained
# air, pump displacement, motor lag, deadband, inertia.
DEFAULT_PARAMS = (
    "Ct",
    "Ba",
    "Af",
    "tau2",
    "air_fraction",
    "Dp",
    "motor_time_constant",
    "driver_deadband",
    "Ja",
)


def parse_params(text: str | None) -> list[IdentParam]:
    """``"Ct,Ba,plant.Af"`` -> catalogue entries (the ``plant.`` prefix is optional)."""
    if text is None:
        return [CATALOGUE[n] for n in DEFAULT_PARAMS]
    names = [n.strip().removeprefix("plant.") for n in text.split(",") if n.strip()]
    if not names:
        raise ParameterError("--params is empty; give NAME,NAME,... (see `ehakit identify -h`)")
    for n in names:
        if n not in CATALOGUE:
            hint = " (a plant field, but not identifiable here)" if n in _fields() else ""
            raise ParameterError(
                f"--params: {n!r} cannot be identified{hint}; choose from {', '.join(CATALOGUE)}"
            )
    if len(set(names)) != len(names):
        raise ParameterError("--params names a parameter twice")
    return [CATALOGUE[n] for n in names]


def _fields() -> set[str]:
    return {f.name for f in dataclasses.fields(PlantParams)}
