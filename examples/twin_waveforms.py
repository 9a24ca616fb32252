"""How the baselines reach their indexes on a rig: error, pump speed and load pressure.

For PID, PIDVFF and STW (paper gains) on the slow and fast light-load scenarios, plots |e|
[deg], the pump speed [rad/s] and the load pressure P1 - P2 [MPa] over the evaluation window,
and prints the load pressure's limit-cycle content (``ehakit.metrics.oscillation``, peaks that
stand out by 0.5 MPa): its peaks per reference period and their median swing.
Smooth tracking gives about one peak per period; dozens at a swing of MPa mean the
controller reaches its indexes through a limit cycle. Usage::

    python examples/twin_waveforms.py [RIG] [OUT.png]     # defaults: paper-rig twin_waveforms.png

An existing OUT.png is never overwritten: pick another name or remove it first.
"""

from __future__ import annotations

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

import ehakit as ek
from ehakit.metrics import oscillation

CONTROLLERS = ("pid", "pidvff", "stw")
#: A load-pressure peak counts if it stands out by this much [Pa] (a limit cycle's swing).
LIMIT_CYCLE_PROMINENCE_PA = 0.5e6
SCENARIOS = ("slow-light", "fast-light")


def main(rig_name: str = "paper-rig", out: str = "twin_waveforms.png") -> None:
    """Plot the waveforms into ``out`` and print one line per run."""
    if Path(out).exists():
        sys.exit(f"{out} exists; give another file name or remove it first")
    rig = ek.load_rig(rig_name)
    fig, axes = plt.subplots(3, 2, figsize=(12, 8), sharex="col")
    print("scenario     controller  Me [deg]  peaks/period  at [Hz]  swing [MPa]")
    for col, scenario_name in enumerate(SCENARIOS):
        scenario = ek.load_scenario(scenario_name)
        for name in CONTROLLERS:
            result = ek.simulate(ek.make_controller(name), scenario, rig)
            log = result.to_pandas().reset_index()
            window = log[log.t >= scenario.duration - scenario.eval_window]
            load_pressure = (window.p1 - window.p2).to_numpy() / 1e6
            cycle = oscillation(
                load_pressure * 1e6,
                rig.timing.sample_time,
                scenario.reference.period,
                LIMIT_CYCLE_PROMINENCE_PA,
            )
            print(
                f"{scenario_name:12s} {name:10s} {result.metrics()['Me_deg']:9.3f} "
                f"{cycle['osc_per_period']:13.0f} {cycle['osc_hz']:8.2f} "
                f"{cycle['osc_swing'] / 1e6:12.2f}"
            )
            axes[0, col].plot(window.t, np.degrees(np.abs(window.ref - window.theta)), label=name)
            axes[1, col].plot(window.t, window.pump_speed, label=name)
            axes[2, col].plot(window.t, load_pressure, label=name)
        axes[0, col].set_title(f"{scenario_name} on {rig_name}")
        axes[2, col].set_xlabel("t [s]")
    axes[0, 0].set_ylabel("|e| [deg]")
    axes[1, 0].set_ylabel("pump speed [rad/s]")
    axes[2, 0].set_ylabel("P1 - P2 [MPa]")
    axes[0, 0].legend()
    fig.tight_layout()
    fig.savefig(out, dpi=100)
    print(f"wrote {out}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
