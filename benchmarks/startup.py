"""Start-up: the whole ``ehakit simulate -c pid -s fast-light`` process against the same
loop as a minimal numba script (``benchmarks/startup_minimal.py``).

Run with ``python benchmarks/startup.py [--runs N]``. Both are run as new processes, in
turn (A B A B ...), after one warm-up each (the compiled code is then in the disk cache):
the wall time and the CPU time (user + system, from the operating system's accounting of
the finished child) of every run, the medians, and the ratio ehakit/script pair by pair,
so that a machine whose speed drifts affects both alike. The two print the same Me, mu
and sigma (checked). The figures in docs/benchmarks.md come from this script.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import statistics
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
EHAKIT = [str(Path(sys.executable).with_name("ehakit")), "simulate", "-c", "pid", "-s",
          "fast-light"]  # fmt: skip
SCRIPT = [sys.executable, str(HERE / "startup_minimal.py")]


def timed(cmd: list[str]) -> tuple[float, float, str]:
    """(wall [s], CPU user + system [s], stdout) of one run of ``cmd`` as a new process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, check=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu, done.stdout


def indexes(ehakit_out: str, script_out: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Me, mu, sigma [deg] from each command's output (3 decimals, as the script prints)."""
    a = tuple(
        round(float(re.search(rf"{k}\s+([\d.]+)", ehakit_out).group(1)), 3)
        for k in ("Me_deg", "mu_deg", "sigma_deg")
    )
    b = tuple(float(v) for v in re.findall(r"(\d+\.\d+) deg", script_out))
    return a, b


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=11, help="counted runs of each")
    args = parser.parse_args(argv)
    _, _, a_out = timed(EHAKIT)  # warm-up: loads (or compiles) the cached code
    _, _, b_out = timed(SCRIPT)
    a_idx, b_idx = indexes(a_out, b_out)
    if a_idx != b_idx:
        raise SystemExit(f"the two loops disagree: ehakit {a_idx}, script {b_idx}")
    rows = {"ehakit": [], "script": []}
    for _ in range(args.runs):
        rows["ehakit"].append(timed(EHAKIT)[:2])
        rows["script"].append(timed(SCRIPT)[:2])
    med = {k: [statistics.median(r[i] for r in v) for i in (0, 1)] for k, v in rows.items()}
    pairs = list(zip(rows["ehakit"], rows["script"], strict=True))
    result = {
        "machine": f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the end",
        "indexes_deg": a_idx,
        "ehakit_s": {"wall": med["ehakit"][0], "cpu": med["ehakit"][1]},
        "script_s": {"wall": med["script"][0], "cpu": med["script"][1]},
        "ratio_wall": statistics.median(a[0] / b[0] for a, b in pairs),
        "ratio_cpu": statistics.median(a[1] / b[1] for a, b in pairs),
        "runs": args.runs,
    }
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
