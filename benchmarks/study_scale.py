"""Benchmark of robustness studies: local throughput, peak memory, and Dask scaling.

    python benchmarks/study_scale.py local --runs 1000 --runs 250   # time and peak memory
    python benchmarks/study_scale.py dask --runs 240 --repeat 3     # 1 vs 2 Dask workers

``local`` runs the issue's target study (examples/studies/fast-light-robustness.toml:
ESMOBC, fast-light, ±20 % on beta, Ct, Ba, Af, Ja, load 1-21 kg) with the run count
replaced, each count in a fresh subprocess, and reports wall time, runs/s, the
extrapolation to 10,000 runs and the peak resident memory of that process (ru_maxrss).
Equal peak memory at different run counts is what "bounded" means here.

``dask`` starts LocalClusters on loopback with 1 and with 2 worker processes (one thread
each), warms every worker up (numba's cache load), and times the same study on each in
turn, ``repeat`` times; the ratio of the best times is the scaling figure. Wall-clock
numbers depend on the machine and its load: they are printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "examples" / "studies" / "fast-light-robustness.toml"


def spec_with_runs(tmp: Path, runs: int, chunk: int | None = None) -> Path:
    """The target spec with ``runs`` (and optionally ``chunk_size``) replaced."""
    text = re.sub(r"(?m)^runs = \d+", f"runs = {runs}", SPEC.read_text())
    if chunk is not None:
        text = re.sub(r"(?m)^chunk_size = \d+", f"chunk_size = {chunk}", text)
    path = tmp / f"spec-{runs}.toml"
    path.write_text(text)
    return path


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its threads [s]."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _local_child(runs: int, workers: int | None) -> None:
    """Run in a fresh process: execute the study and its outputs; print one JSON line."""
    from ehakit.study import execute_study, finish_montecarlo, load_study

    with tempfile.TemporaryDirectory() as tmp:
        study = load_study(spec_with_runs(Path(tmp), runs))
        # Warm-up outside the timing: numba loads the compiled kernels from its cache.
        from ehakit.study.runs import run_chunk

        run_chunk(study, 0, threads=workers)
        c0 = _cpu_seconds()
        t0 = time.perf_counter()
        report = execute_study(study, Path(tmp) / "out", workers=workers)
        t1 = time.perf_counter()
        cpu = _cpu_seconds() - c0
        finish_montecarlo(study, report, figures=True)
        t2 = time.perf_counter()
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    result = {"runs": runs, "execute_s": t1 - t0, "cpu_s": cpu, "finish_s": t2 - t1}
    print(json.dumps({**result, "peak_mib": peak_mib, "load": os.getloadavg()[0]}))


def local(run_counts: list[int], workers: int | None) -> None:
    """Each run count in its own subprocess; print time, rate and peak memory."""
    print(f"local, workers={workers or 'all cores'}: issue target study, fresh process each")
    heads = ["runs", "execute [s]", "runs/s", "CPU ms/run", "outputs [s]", "10k: wall [s]"]
    heads += ["10k: CPU/cores [s]", "peak RSS [MiB]", "load"]
    widths = [6, 12, 7, 11, 12, 14, 19, 15, 5]
    print(" ".join(f"{h:>{w}}" for h, w in zip(heads, widths, strict=True)))
    for runs in run_counts:
        cmd = [sys.executable, __file__, "_local_child", "--runs", str(runs)]
        if workers:
            cmd += ["--workers", str(workers)]
        out = subprocess.run(cmd, capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        rate = r["runs"] / r["execute_s"]
        cpu_ms = 1e3 * r["cpu_s"] / r["runs"]
        cores = workers or os.cpu_count()
        print(
            f"{r['runs']:>6} {r['execute_s']:>12.1f} {rate:>7.1f} {cpu_ms:>11.1f} "
            f"{r['finish_s']:>12.1f} {10_000 / rate:>14.0f} {10 * cpu_ms / cores:>19.0f} "
            f"{r['peak_mib']:>15.0f} {r['load']:>5.1f}"
        )


def dask(runs: int, chunk: int, repeat: int) -> None:
    """Time the same study on LocalClusters of 1 and 2 single-thread worker processes.

    Both clusters stay up and the timings alternate between them ``repeat`` times; the
    best (shortest) time of each is compared, which discounts bursts of other load.
    """
    from distributed import Client, LocalCluster

    from ehakit.study import execute_study, load_study
    from ehakit.study.runs import run_chunk

    def start(n: int):
        cluster = LocalCluster(
            n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
            dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR,
        )  # fmt: skip
        client = Client(cluster)
        client.wait_for_workers(n)
        return cluster, client

    best: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        study = load_study(spec_with_runs(Path(tmp), runs, chunk))
        clusters = {n: start(n) for n in (1, 2)}
        try:
            for _, client in clusters.values():
                # Warm every worker (imports, numba cache load) outside the timing.
                for address in client.nthreads():
                    client.submit(run_chunk, study, 0, 1, workers=[address], pure=False).result()
            for rep in range(repeat):
                for n, (_, client) in clusters.items():
                    c0 = sum(client.run(_cpu_seconds).values())
                    t0 = time.perf_counter()
                    execute_study(study, Path(tmp) / f"out-{n}-{rep}", client=client)
                    wall = time.perf_counter() - t0
                    cpu = sum(client.run(_cpu_seconds).values()) - c0
                    best[n] = min(best.get(n, wall), wall)
                    print(
                        f"{n} worker(s): {runs} runs in {wall:.1f} s = {runs / wall:.1f} runs/s;"
                        f" worker CPU {1e3 * cpu / runs:.1f} ms/run; "
                        f"load {os.getloadavg()[0]:.1f}"
                    )
        finally:
            for cluster, client in clusters.values():
                client.close()
                cluster.close()
    print(
        f"best of {repeat}: 1 worker {runs / best[1]:.1f} runs/s, 2 workers "
        f"{runs / best[2]:.1f} runs/s; throughput ratio {best[1] / best[2]:.2f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("mode", choices=["local", "dask", "_local_child"])
    parser.add_argument("--runs", type=int, action="append")
    parser.add_argument("--workers", type=int, default=None)
    parser.add_argument("--chunk", type=int, default=20, help="points per chunk (dask mode)")
    parser.add_argument("--repeat", type=int, default=3, help="alternating repeats (dask)")
    args = parser.parse_args()
    if args.mode == "_local_child":
        _local_child(args.runs[0], args.workers)
    elif args.mode == "local":
        local(args.runs or [1000, 250], args.workers)
    else:
        dask((args.runs or [240])[0], args.chunk, args.repeat)


if __name__ == "__main__":
    main()
