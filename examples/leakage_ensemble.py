"""An illustrative ensemble for ``ehakit reproduce --ensemble``: the leakage over decades,
crossed with two readings of the baseline gains. Not a posterior: every member has the
same weight, whatever the paper's evidence says about it.

The two sides of the conflict measured in issue 19 are both in it: Table 1's leakage
(ESMOBC's own model; ESMOBC smooth) and leakages down to 1e-14 m³/(s·Pa) (the slow baseline
tables; ESMOBC at the pump limit); the readings are the paper's gains as rad -> rad/s, and
PID/PIDVFF read deg -> rpm with STW deg -> rad/s. docs/reading-the-report.md reads the
report it gives. Usage::

    python examples/leakage_ensemble.py leak.parquet
    ehakit reproduce --ensemble leak.parquet --out results-leak
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from ehakit.evidence import Ensemble, Member, save_ensemble

#: Table 1's leakage coefficient [m³/(s·Pa)] (ESMOBC's design model keeps it).
TABLE1_CT = 4.267e-12
#: The two readings of the baseline gains (controller -> gain_units).
READINGS = {
    "rad": {"pid": "rad-rad/s", "pidvff": "rad-rad/s", "stw": "rad-rad/s"},
    "deg": {"pid": "deg-rpm", "pidvff": "deg-rpm", "stw": "deg-rad/s"},
}


def leakage_ensemble(n_leakages: int = 16) -> Ensemble:
    """``n_leakages`` leakages log-spaced from 1e-14 to Table 1's, times the two readings."""
    members = []
    for i, ct in enumerate(np.geomspace(1e-14, TABLE1_CT, n_leakages)):
        for label, reading in READINGS.items():
            members.append(Member(f"ct{i:02d}-{label}", {"plant.Ct": float(ct)}, reading))
    summary = [
        f"An illustration, not a posterior: {len(members)} rigs of Table 1 with the leakage "
        f"Ct log-spaced over 1e-14 to {TABLE1_CT:g} m³/(s·Pa) ({n_leakages} values), each "
        "with the baseline gains read rad -> rad/s and PID/PIDVFF deg -> rpm, STW deg -> "
        "rad/s; equal weights.",
        "Its bands show how far the leakage and the gain reading move each cell; the "
        "probabilities count rigs, not evidence.",
    ]
    return Ensemble(
        members=tuple(members),
        base="table1",
        evidence="illustration (leakage x reading grid, equal weights)",
        parameters=("plant.Ct", "reading"),
        provenance={
            "summary": summary,
            "diagnostics": {"sampler": "none (a grid)"},
            "script": "examples/leakage_ensemble.py",
        },
    )


def main(argv: list[str]) -> None:
    """Write the ensemble to the path given (default ``leak.parquet``)."""
    path = Path(argv[1] if len(argv) > 1 else "leak.parquet")
    print(save_ensemble(leakage_ensemble(), path))


if __name__ == "__main__":
    main(sys.argv)
