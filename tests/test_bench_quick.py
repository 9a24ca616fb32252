"""The benchmark suite runs in quick mode, its peers agree with ehakit, results.json has
the issue's form. No timing is asserted: the numbers depend on the machine and its load."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
REQUIRED_ROWS = [
    "ehakit",
    "python-loop",
    "scipy-odeint",
    "scipy-lsoda",
    "scipy-radau",
    "python-control-flat-numba",
    "python-control-dt-numba",
    "python-control-dt",
    "python-control-ivp",
]
# The all-discrete python-control rows run ehakit's own RK4 substeps (compiled, or the same
# operations in NumPy), so they reproduce ehakit's log to rounding, not to a tolerance.
SAME_ARITHMETIC = ("python-control-flat-numba", "python-control-dt-numba", "python-control-dt")
# Over the first second (or a shorter span) every integrator tracks the reference loop
# (RK4 at 10x the substeps) to ~1e-7 deg; the encoder's count is 0.018 deg.
ANGLE_TOL_DEG = 1e-5


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict:
    pytest.importorskip("control")
    out = tmp_path_factory.mktemp("bench") / "results.json"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "run.py"), "--quick", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return json.loads(out.read_text())


def _positive(x) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x) and x > 0


def test_results_have_the_stated_form(results):
    assert isinstance(results["machine"], str) and results["machine"]
    names = [r["name"] for r in results["rows"]]
    assert names[: len(REQUIRED_ROWS)] == REQUIRED_ROWS
    assert set(names) <= {*REQUIRED_ROWS, "bdsim"}
    for row in results["rows"]:
        assert _positive(row["wall_s"]), row
        assert _positive(row["ratio_to_ehakit"]), row
        assert row["max_angle_diff_deg"] >= 0.0
        assert row["max_angle_diff_vs_ehakit_deg"] >= 0.0
    assert results["rows"][0]["ratio_to_ehakit"] == 1.0
    batch = results["batch"]
    assert batch["runs"] > 0
    for key in ("wall_s", "runs_per_s", "loop_runs_per_s"):
        assert _positive(batch[key]), key
    assert batch["diverged"] == 0
    assert set(batch["variants"]) == {"pinned", "default", "plant-only"}
    for name, variant in batch["variants"].items():
        assert _positive(variant["wall_s"]) and variant["diverged"] == 0, name
    assert batch["variants"]["plant-only"]["over_plant_only"] == 1.0
    floor = results["floor"]
    assert _positive(floor["per_run_s"])
    assert isinstance(floor["note"], str) and floor["note"]
    assert floor["counts_rk4_substep"]["sqrt"] == 16  # 4 roots per RHS, 4 RHS per step


def test_every_peer_agrees_with_ehakit_on_the_angle(results):
    for row in results["rows"]:
        assert row["max_angle_diff_deg"] < ANGLE_TOL_DEG, row


def test_the_all_discrete_python_control_rows_reproduce_ehakit(results):
    rows = {r["name"]: r for r in results["rows"]}
    for name in SAME_ARITHMETIC:
        assert rows[name]["max_angle_diff_vs_ehakit_deg"] < 1e-9, rows[name]
