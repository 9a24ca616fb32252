"""How the ESMO's boundary-layer gain L = eta/eps shapes ESMOBC's tracking.

Runs ESMOBC with the paper's gains on a rig for several L (eta fixed) and prints Me, mu_e
and the total variation of u per scenario. Usage::

    python examples/esmo_gain_scan.py [RIG]
"""

from __future__ import annotations

import sys

import ehakit as ek


def main(rig_name: str = "table1") -> None:
    """Print the scan table for ``rig_name`` (a preset or TOML path)."""
    rig = ek.load_rig(rig_name)
    eta = ek.ESMO().eta
    print(f"rig {rig.name}, eta = {eta} rad/s; Me/mu in deg, u_tv in rad/s")
    print(f"{'L [1/s]':>8} " + " ".join(f"{s:>30}" for s in ek.scenario_names()))
    for gain in (140, 180, 250, 360, 500, 1000):
        cells = []
        for scenario in ek.scenario_names():
            ctrl = ek.make_controller("esmobc", **{"observer.eps": eta / gain})
            try:
                m = ek.simulate(ctrl, scenario, rig).metrics()
                cells.append(f"{m['Me_deg']:.3f}/{m['mu_deg']:.3f}/{m['u_tv']:.2e}")
            except ek.SimulationError as exc:
                cells.append(f"diverged at {exc.time:.2f} s")
        print(f"{gain:>8} " + " ".join(f"{c:>30}" for c in cells))


if __name__ == "__main__":
    main(*sys.argv[1:])
