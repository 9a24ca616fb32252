"""Parameter sets of the truth rig (plant, sensor, timing) and of the controller's model.

The controller's nominal model (:class:`ModelParams`) and the simulated truth
(:class:`PlantParams`) are separate sets, so any model mismatch is explicit data.
All values are SI; pressures are absolute unless the name says otherwise.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from ehakit.params.spec import ParameterError, replace_checked, spec, validate

INF = float("inf")


@dataclass(frozen=True)
class ModelParams:
    """The controller's and observer's nominal model: the paper's Table 1."""

    Ja: float = spec(0.25, 0, 1e3, "kg·m²", "actuator inertia (Table 1)", lo_open=True)
    Da: float = spec(5.8442e-6, 0, 1e-2, "m³/rad", "actuator displacement (Table 1)", lo_open=True)
    Ba: float = spec(10.0, 0, 1e4, "N·m·s/rad", "viscous friction (Table 1)")
    Af: float = spec(10.0, 0, 1e4, "N·m", "Coulomb friction magnitude (Table 1)")
    tau1: float = spec(100.0, 0, 1e5, "s/rad", "friction shape Sf, fast tanh (Sec. 4.1)")
    tau2: float = spec(5.0, 0, 1e5, "s/rad", "friction shape Sf, slow tanh (Sec. 4.1)")
    Ct: float = spec(4.267e-12, 0, 1e-9, "m³/(s·Pa)", "total internal leakage (Table 1)")
    beta: float = spec(1.5e9, 1e6, 1e10, "Pa", "effective bulk modulus (Table 1)")
    Dp: float = spec(0.1544e-7, 0, 1e-4, "m³/rad", "pump displacement (Table 1)", lo_open=True)
    V01: float = spec(
        1.25e-5, 0, 1.0, "m³", "forward chamber initial volume (Table 1)", lo_open=True
    )
    V02: float = spec(
        2.27e-5, 0, 1.0, "m³", "reverse chamber initial volume (Table 1)", lo_open=True
    )

    def __post_init__(self) -> None:
        validate(self, "model.")


@dataclass(frozen=True)
class PlantParams:
    """The simulated truth: rotary vane actuator, pump and motor, valves, load."""

    # Mechanics (Table 1 unless said otherwise)
    Ja: float = spec(0.25, 0, 1e3, "kg·m²", "actuator inertia without the load", lo_open=True)
    Da: float = spec(5.8442e-6, 0, 1e-2, "m³/rad", "actuator displacement", lo_open=True)
    Ba: float = spec(10.0, 0, 1e4, "N·m·s/rad", "viscous friction")
    Af: float = spec(10.0, 0, 1e4, "N·m", "Coulomb friction magnitude")
    tau1: float = spec(100.0, 0, 1e5, "s/rad", "Sf = tanh(tau1 v) - tanh(tau2 v), fast term")
    tau2: float = spec(5.0, 0, 1e5, "s/rad", "Sf slow term (Stribeck hump width)")
    mass: float = spec(1.0, 0, 1e3, "kg", "hanging load; scenarios override it")
    pulley_radius: float = spec(
        0.05, 0, 1.0, "m", "pulley radius (not in the paper; 50 mm is a bench-size pulley)"
    )
    gravity: float = spec(9.81, 0, 100, "m/s²", "gravitational acceleration")
    # Fluid and chambers
    beta: float = spec(1.5e9, 1e6, 1e10, "Pa", "bulk modulus of the air-free oil")
    air_fraction: float = spec(
        0.0,
        0,
        0.2,
        "-",
        "entrained air volume fraction at tank pressure (isothermal); softens the oil at low "
        "pressure and acts as a natural pressure floor",
    )
    Ct: float = spec(4.267e-12, 0, 1e-9, "m³/(s·Pa)", "total internal leakage Ca + Cp")
    pump_leak_share: float = spec(
        0.95,
        0,
        1,
        "-",
        "share Cp/Ct of leakage inside the pump, cut off when V1/V2 close; the paper's V1/V2 "
        "hold the load, so most of Table 1's large leakage must sit on the pump side",
    )
    Dp: float = spec(0.1544e-7, 0, 1e-4, "m³/rad", "pump displacement", lo_open=True)
    V01: float = spec(1.25e-5, 0, 1.0, "m³", "forward chamber volume at theta = 0", lo_open=True)
    V02: float = spec(2.27e-5, 0, 1.0, "m³", "reverse chamber volume at theta = 0", lo_open=True)
    rho: float = spec(860.0, 500, 2000, "kg/m³", "oil density (mineral oil 850-870)")
    p_tank: float = spec(
        101325.0, 0, 1e6, "Pa abs", "reservoir pressure (vented power pack)", lo_open=True
    )
    p_vapour: float = spec(
        2000.0, 0, 1e5, "Pa abs", "vapour pressure: the chamber floor", lo_open=True
    )
    p_low_initial: float = spec(
        3e5,
        0,
        5e7,
        "Pa abs",
        "initial pressure of the lower chamber (trapped by V1/V2)",
        lo_open=True,
    )
    # Valves: Q = Cd A sqrt(2/rho) dp / (dp^2 + p_critical^2)^(1/4)
    Cd: float = spec(0.61, 0, 1, "-", "orifice discharge coefficient", lo_open=True)
    p_critical: float = spec(
        5e3, 0, 1e6, "Pa", "laminar-turbulent transition pressure", lo_open=True
    )
    leak_area: float = spec(1e-12, 0, 1e-6, "m²", "area of a closed valve (keeps flow smooth)")
    makeup_crack: float = spec(3e4, 0, 1e6, "Pa", "V5/V6 cracking pressure difference")
    makeup_open: float = spec(1e5, 0, 1e7, "Pa", "V5/V6 opening range above cracking", lo_open=True)
    makeup_area: float = spec(2e-5, 0, 1e-3, "m²", "V5/V6 full-open area (about 5 mm bore)")
    relief_setting: float = spec(
        1e7, 0, 1e9, "Pa", "V3/V4 cracking pressure above tank", lo_open=True
    )
    relief_override: float = spec(
        5e5, 0, 1e8, "Pa", "V3/V4 opening range (5 % of setting)", lo_open=True
    )
    relief_area: float = spec(5e-7, 0, 1e-3, "m²", "V3/V4 full-open area (passes > pump flow)")
    pocv_speed_crack: float = spec(
        2.0, 0, 1e3, "rad/s", "pump speed at which V1/V2 start to open (pilot pressure)"
    )
    pocv_speed_open: float = spec(
        10.0, 0, 1e4, "rad/s", "pump speed at which V1/V2 are open", lo_open=True
    )
    # Pump drive
    pump_speed_max: float = spec(2000.0, 0, 1e5, "rad/s", "pump speed saturation", lo_open=True)
    pump_accel_max: float = spec(1e5, 0, 1e8, "rad/s²", "pump slew limit", lo_open=True)
    motor_time_constant: float = spec(0.0, 0, 1.0, "s", "first-order motor lag (0: ideal)")
    driver_deadband: float = spec(0.0, 0, 1e4, "rad/s", "driver deadband on the command")

    def __post_init__(self) -> None:
        validate(self, "plant.")
        if self.pocv_speed_open <= self.pocv_speed_crack:
            raise ParameterError(
                "plant.pocv_speed_open must exceed plant.pocv_speed_crack "
                f"({self.pocv_speed_open:g} <= {self.pocv_speed_crack:g} rad/s)"
            )
        if self.p_vapour >= self.p_tank:
            raise ParameterError("plant.p_vapour must be below plant.p_tank")

    @property
    def load_torque(self) -> float:
        """Gravity torque of the hanging load on the shaft [N·m] (acts towards -theta)."""
        return self.mass * self.gravity * self.pulley_radius

    @property
    def inertia(self) -> float:
        """Total inertia: actuator plus the load through the pulley [kg·m²]."""
        return self.Ja + self.mass * self.pulley_radius**2


@dataclass(frozen=True)
class SensorParams:
    """Encoder and the computer between it and the driver."""

    counts_per_rev: float = spec(
        20000, 0, 1e9, "1/rev", "encoder counts (5000 pulses x4 decoding; 0: ideal)", integer=True
    )
    noise_std: float = spec(0.0, 0, 1.0, "rad", "seeded white noise added to the angle")
    delay_samples: float = spec(
        0, 0, 1000, "samples", "computation delay from measurement to actuation", integer=True
    )

    def __post_init__(self) -> None:
        validate(self, "sensor.")


@dataclass(frozen=True)
class TimingParams:
    """Sampled-data timing of the controller and of the plant integration."""

    sample_time: float = spec(
        1e-3, 0, 1.0, "s", "controller period (1 kHz is typical)", lo_open=True
    )
    substeps: float = spec(
        10, 1, 10000, "-", "fixed RK4 plant steps per sample (100 us at 1 kHz)", integer=True
    )

    def __post_init__(self) -> None:
        validate(self, "timing.")


SECTIONS = {"plant": PlantParams, "sensor": SensorParams, "timing": TimingParams}


@dataclass(frozen=True)
class Rig:
    """A complete simulated rig: truth plant, sensor and timing, plus its provenance."""

    plant: PlantParams = dataclasses.field(default_factory=PlantParams)
    sensor: SensorParams = dataclasses.field(default_factory=SensorParams)
    timing: TimingParams = dataclasses.field(default_factory=TimingParams)
    name: str = "custom"
    description: str = ""

    def __post_init__(self) -> None:
        for section in SECTIONS:
            validate(getattr(self, section), f"{section}.")

    @classmethod
    def from_dict(
        cls, data: dict, name: str = "custom", source: str = "", base: Rig | None = None
    ) -> Rig:
        """Build a rig from ``{"plant": {...}, "sensor": {...}, "timing": {...}}``.

        Values not given come from ``base`` (default: the built-in field defaults, i.e.
        Table 1). Unknown sections or keys raise :class:`ParameterError` naming them.
        """
        where = f"{source}: " if source else ""
        # "readings": the gain reading that goes with a calibrated rig (ehakit.evidence)
        meta_keys = {"name", "description", "provenance", "base", "readings"}
        unknown = sorted(set(data) - set(SECTIONS) - meta_keys)
        if unknown:
            raise ParameterError(
                f"{where}unknown section [{unknown[0]}]; known: {', '.join(SECTIONS)}"
            )
        parts = {}
        for section, section_cls in SECTIONS.items():
            values = data.get(section, {})
            if not isinstance(values, dict):
                raise ParameterError(f"{where}[{section}] must be a table")
            try:
                start = getattr(base, section) if base is not None else section_cls()
                parts[section] = replace_checked(start, f"{section}.", **values)
            except ParameterError as exc:
                raise ParameterError(f"{where}{exc}") from None
        return cls(
            **parts,
            name=str(data.get("name", name)),
            description=str(data.get("description", "")),
        )

    def to_dict(self) -> dict:
        """Plain-data form, as written to ``results.json`` and TOML."""
        out: dict[str, Any] = {"name": self.name, "description": self.description}
        for section in SECTIONS:
            out[section] = dataclasses.asdict(getattr(self, section))
        return out

    def with_overrides(self, overrides: dict[str, Any]) -> Rig:
        """Return a copy with ``{"plant.Af": 12.0, "timing.substeps": 20}`` applied."""
        grouped: dict[str, dict[str, Any]] = {}
        for key, value in overrides.items():
            section, _, name = key.partition(".")
            if section not in SECTIONS or not name:
                raise ParameterError(
                    f"unknown rig parameter {key!r}; use plant.NAME, sensor.NAME or timing.NAME"
                )
            grouped.setdefault(section, {})[name] = value
        parts = {
            s: replace_checked(getattr(self, s), f"{s}.", **grouped.get(s, {})) for s in SECTIONS
        }
        return dataclasses.replace(self, **parts)
