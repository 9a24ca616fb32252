"""How ESMOBC with the paper's gains reacts to motor dynamics the paper did not model.

Prints Me, mu_e and the share of samples at the pump limit on air-friction-rig (the default
rig until issue 15, whose motor is ideal and pump limit far) for a few
motor lags and slew limits. Usage::

    python examples/motor_sensitivity.py
"""

from __future__ import annotations

import ehakit as ek

CASES = (
    {"plant.motor_time_constant": 0.0},
    {"plant.motor_time_constant": 0.001, "plant.pump_accel_max": 1e7},
    {"plant.motor_time_constant": 0.002, "plant.pump_accel_max": 1e7},
    {"plant.motor_time_constant": 0.002, "plant.pump_accel_max": 1e5},
    {"plant.motor_time_constant": 0.005, "plant.pump_accel_max": 1e7},
)


def main() -> None:
    """Print one line per motor variant of air-friction-rig."""
    rig = ek.load_rig("air-friction-rig")
    print("lag [ms]  slew [rad/s²]  scenario     Me [deg]  mu [deg]  at limit")
    for case in CASES:
        variant = rig.with_overrides(case)
        for scenario in ("slow-light", "fast-light"):
            m = ek.simulate(ek.make_controller("esmobc"), scenario, variant).metrics()
            print(
                f"{1e3 * variant.plant.motor_time_constant:8.1f}  "
                f"{variant.plant.pump_accel_max:13.0e}  {scenario:11s} "
                f"{m['Me_deg']:9.3f} {m['mu_deg']:9.3f} {m['sat_frac']:9.1%}"
            )


if __name__ == "__main__":
    main()
