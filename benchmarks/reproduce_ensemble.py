"""``ehakit reproduce`` over an ensemble against the default rig alone, in one session.

    python benchmarks/reproduce_ensemble.py [ENSEMBLE] [--repeats N]

Runs ``ehakit reproduce --ensemble none`` (the default rig only: today's reproduce) and
``ehakit reproduce --ensemble ENSEMBLE`` in turn, ``--repeats`` times each (warm kernel
cache, one warm-up of each first), as whole processes, and prints the wall and CPU time of
each, the load average beside them and the ratio ensemble / default-rig-only pair by pair
(the median is the figure to quote; the target is <= 3). ENSEMBLE defaults to the
illustrative 32-rig ensemble of examples/leakage_ensemble.py, written to a temporary
folder.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
EHAKIT = [sys.executable, "-m", "ehakit.cli", "reproduce"]


def timed(args: list[str]) -> tuple[float, float]:
    """Wall and CPU seconds (user + sys) of one child process running ``args``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(args, check=True, capture_output=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("ensemble", nargs="?", help="ensemble name or Parquet file")
    parser.add_argument("--repeats", type=int, default=3)
    opts = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        ensemble = opts.ensemble
        if ensemble is None:
            sys.path.insert(0, str(HERE.parent / "examples"))
            from leakage_ensemble import leakage_ensemble

            from ehakit.evidence import save_ensemble

            ensemble = str(save_ensemble(leakage_ensemble(), Path(tmp) / "leak.parquet"))
        alone = [*EHAKIT, "--out", f"{tmp}/alone", "--force", "--ensemble", "none"]
        over = [*EHAKIT, "--out", f"{tmp}/over", "--force", "--ensemble", ensemble]
        timed(alone)  # warm-up: kernel cache, imports, output folders
        timed(over)
        ratios = []
        print(f"ensemble {ensemble}; {opts.repeats} pairs, warm cache")
        for i in range(opts.repeats):
            load = os.getloadavg()[0]
            a_wall, a_cpu = timed(alone)
            b_wall, b_cpu = timed(over)
            ratios.append((b_wall / a_wall, b_cpu / a_cpu))
            print(f"pair {i + 1} (load {load:.1f}): default rig only {a_wall:.1f} s wall "
                  f"{a_cpu:.1f} s CPU; over the ensemble {b_wall:.1f} s wall {b_cpu:.1f} s "
                  f"CPU; ratio wall {ratios[-1][0]:.2f}, CPU {ratios[-1][1]:.2f}")  # fmt: skip
        wall = statistics.median(r[0] for r in ratios)
        cpu = statistics.median(r[1] for r in ratios)
        print(f"median ratio over the ensemble / default rig only: wall {wall:.2f}, CPU {cpu:.2f} "
              f"(target <= 3); load now {os.getloadavg()[0]:.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
