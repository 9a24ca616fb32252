"""Speed of the posterior calibration (``ehakit calibrate``): rig evaluations per second.

    python benchmarks/evidence.py            # 256 prior rigs + a 40-walker chain (~3 min)
    python benchmarks/evidence.py --quick    # 64 rigs, a short chain (~1 min)

The target (issue 19): a posterior over >= 8 parameters from >= 10^4 rig evaluations (the
nine baseline runs of a rig plus ESMOBC's fast-light run with its log) in <= 30 min on the
idle 2-core machine. The machine is shared, so every line is also a ratio to a reference
batch timed in the same run: 1000 fast-light ESMOBC runs (the batch line of
benchmarks/run.py, measured 3.45-3.53 s on the idle machine, docs/benchmarks.md). The idle
projection scales the measured time by (3.45 s / the reference batch now). The load
average is printed beside every timing.

Rows:

* ``reference``: the 1000-run batch;
* ``cold``: N rigs drawn from the prior through :class:`~ehakit.evidence.Likelihood`, cache
  empty (every run simulated): seconds per rig evaluation;
* ``engine``: the same runs through plain ``simulate_batch`` without reductions or logs,
  so ``cold / engine`` is the likelihood's own overhead;
* ``chain``: a short emcee chain (stretch, DE and cached reading moves): seconds per
  evaluation as the sampler sees them.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from ehakit.control import make_controller  # noqa: E402
from ehakit.evidence.likelihood import ESMOBC_SCENARIO, Likelihood  # noqa: E402
from ehakit.evidence.prior import Prior  # noqa: E402
from ehakit.evidence.sampler import Budget, sample  # noqa: E402
from ehakit.sim.batch import RunSpec, simulate_batch  # noqa: E402
from run import mc_runs  # noqa: E402

#: The reference batch's wall time on the idle machine (docs/benchmarks.md, main fdf710d).
REFERENCE_IDLE_S = 3.45
TARGET_EVALUATIONS = 10_000
TARGET_MIN = 30.0


def load() -> str:
    return "load " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def reference() -> float:
    runs = mc_runs(1000, 10.0, ctrl=make_controller("esmobc"), rig_name="table1-low-leak")
    simulate_batch(runs[:16])
    t = time.perf_counter()
    simulate_batch(runs)
    return time.perf_counter() - t


def engine_only(lk: Likelihood, z: np.ndarray) -> float:
    """The same runs as ``lk(z)`` through plain simulate_batch (no reductions, no logs)."""
    runs = []
    for row in z:
        overrides, readings = lk.prior.decode(row)
        rig = lk._base.with_overrides(overrides)
        for scen, ctrl in lk._pairs():
            runs.append(RunSpec(lk._baselines[(ctrl, readings[ctrl])], lk._scen[scen], rig))
        runs.append(RunSpec(lk._esmobc, lk._scen[ESMOBC_SCENARIO], rig))
    t = time.perf_counter()
    simulate_batch(runs)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    n = 64 if args.quick else 256
    prior = Prior()
    lk = Likelihood(prior, "both")
    lk(prior.draw(2, np.random.default_rng(0)))  # compile and warm every kernel
    ref = reference()
    print(f"reference: 1000 fast-light ESMOBC runs {ref:.2f} s ({load()})")
    scale = REFERENCE_IDLE_S / ref
    z = prior.draw(n, np.random.default_rng(1))
    lk = Likelihood(prior, "both")
    t = time.perf_counter()
    lk(z)
    cold = (time.perf_counter() - t) / n
    print(f"cold: {n} prior rigs, {lk.runs_simulated} runs, {cold * 1e3:.0f} ms per rig "
          f"({load()}); idle projection {cold * scale * 1e3:.0f} ms")  # fmt: skip
    eng = engine_only(lk, z) / n
    print(f"engine: same runs, plain simulate_batch {eng * 1e3:.0f} ms per rig; "
          f"likelihood / engine = {cold / eng:.2f} ({load()})")  # fmt: skip
    steps = 2 if args.quick else 6
    budget = Budget("bench", walkers=40, steps=steps, chunk=steps, init_factor=1)
    lk = Likelihood(prior, "both")
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        sample(Path(tmp) / "chain", lk, budget, seed=1)
        wall = time.perf_counter() - t
    per = wall / lk.evaluations
    print(
        f"chain: {budget.walkers} walkers x {steps} steps, {lk.evaluations} evaluations, "
        f"{lk.runs_simulated} runs simulated, {per * 1e3:.0f} ms per evaluation ({load()})"
    )
    for what, sec in (("cold rigs", cold), ("chain", per)):
        minutes = TARGET_EVALUATIONS * sec / 60
        idle = minutes * scale
        print(f"projection ({what}): {TARGET_EVALUATIONS} evaluations {minutes:.1f} min now, "
              f"{idle:.1f} min idle (x{scale:.2f} from the reference); target {TARGET_MIN:g} "
              f"min: {'met' if idle <= TARGET_MIN else 'missed'}")  # fmt: skip


if __name__ == "__main__":
    main()
