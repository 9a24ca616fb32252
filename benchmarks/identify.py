"""Benchmark of ``ehakit identify`` from the default rig: a simulate-CSV log and a runtime log.

    python benchmarks/identify.py [--case csv|runtime] [--params 6|9|NAME,...]
                                  [--duration 60] [--workers N]

A hidden truth rig departs from ``table1-low-leak`` (the default rig when issue 20 was
filed; the search starts there, named explicitly so the case stays the same) in every parameter
fitted (leakage 100x, friction, air, pump, inertia; with ``--params 9`` also a 4 ms motor
lag, a 2 rad/s deadband and the Stribeck width). PID tracks a multisine from ``ehakit
excite``:

* ``csv``: ``ehakit simulate --csv`` on the hidden rig (encoder 20 000 counts/rev with
  0.3 mrad noise; the CSV has the simulated chamber pressures, 20 kPa noise added);
* ``runtime``: ``ehakit rig serve --rig hidden.toml --pressure`` and ``ehakit run``
  against it in real time; the log is ``run/log.parquet`` with ``send_ms``.

The log is identified from ``table1-low-leak`` (global stage on). Prints the wall time
(targets on the 2-core machine: 6 parameters <= 120 s, 9 <= 300 s), the load average
before and after, the replays it took as a ratio to one replay of the whole log and to one
closed-loop simulation measured in the same run, and the values against the truth.
Wall-clock numbers depend on the machine's load: printed, never asserted.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import ehakit as ek
from ehakit.ident.excite import Design, design, scenario_toml
from ehakit.ident.fit import build_problem, initial_states
from ehakit.ident.logs import read_log
from ehakit.ident.pipeline import identify
from ehakit.ident.space import parse_params

BASE = "table1-low-leak"
TRUTH6 = {
    "Ct": 1.0e-12,  # 100x the default rig's leakage
    "Ba": 13.0,
    "Af": 14.5,
    "air_fraction": 0.003,
    "Dp": 1.1 * 0.1544e-7,
    "Ja": 0.32,
}
TRUTH9 = {**TRUTH6, "tau2": 6.5, "motor_time_constant": 4e-3, "driver_deadband": 2.0}
NOISE = {"sensor.noise_std": 3e-4}
SETS = {"6": ",".join(TRUTH6), "9": ",".join(TRUTH9)}


def load() -> str:
    return f"{os.getloadavg()[0]:.1f}"


def csv_log(scen, truth, folder: Path):
    from ehakit.sim.kernel import COL

    res = ek.simulate(ek.make_controller("pid"), scen, truth, seed=1)
    rng = np.random.default_rng(5)
    for c in ("p1", "p2"):  # the pressure sensors' noise
        res.log[:, COL[c]] += rng.normal(0.0, 2e4, len(res["t"]))
    res.to_csv(folder / "log.csv")
    return read_log(folder / "log.csv")


def runtime_log(scen, truth_file: Path, folder: Path):
    exp = folder / "exp.toml"
    exp.write_text(scenario_toml(scen))
    rig = subprocess.Popen(
        [sys.executable, "-m", "ehakit.cli", "rig", "serve", "--rig", str(truth_file),
         "--pressure", "--port", "0", "--start-angle", "35"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    port = int(rig.stdout.readline().split(":")[2].split()[0])
    try:
        subprocess.run(
            [sys.executable, "-m", "ehakit.cli", "run", "-c", "pid", "-s", str(exp),
             "--hardware", f"udp://127.0.0.1:{port}", "--out", str(folder / "run"),
             "--rig", BASE, "--max-overruns", "100000", "--link-timeout-ms", "200"],
            check=True,
        )  # fmt: skip
    finally:
        rig.send_signal(signal.SIGTERM)
        rig.wait(timeout=10)
    doc = json.loads((folder / "run" / "run.json").read_text())
    print(f"run: {doc['state']}, missed deadlines {doc['missed_deadlines']}, "
          f"lateness ms {doc['lateness_ms']}")  # fmt: skip
    return read_log(folder / "run" / "log.parquet")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=("csv", "runtime"), default="csv")
    ap.add_argument("--params", default="6", help="6, 9 or NAME,...")
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    names = SETS.get(args.params, args.params)
    params = parse_params(names)
    base = ek.load_rig(BASE)
    values = {**TRUTH9}
    truth = base.with_overrides({**{f"plant.{n}": values[n] for n in names.split(",")}, **NOISE})
    scen = design(Design(duration=args.duration, f_min=max(0.05, 2.0 / args.duration)), base)
    print(f"load average before: {load()} on {os.cpu_count()} cores")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        if args.case == "csv":
            log = csv_log(scen, truth, folder)
        else:
            truth_file = folder / "hidden.toml"
            truth_file.write_text(
                f'base = "{BASE}"\n[plant]\n'
                + "".join(f"{n} = {values[n]!r}\n" for n in names.split(","))
            )
            log = runtime_log(scen, truth_file, folder)
        ctrl = ek.make_controller("pid")
        ek.simulate(ctrl, scen, truth, seed=1)  # compiled
        t0 = time.perf_counter()
        ek.simulate(ctrl, scen, truth, seed=1)
        t_sim = time.perf_counter() - t0
        prob = build_problem([log], base, params, 0.2, args.workers)
        ln = np.log([p.start(base, prob.delay_default) for p in prob.params])
        x0 = initial_states(prob, ln[None])[0]
        prob.replay(ln[None], x0)
        t0 = time.perf_counter()
        for _ in range(3):
            prob.replay(ln[None], x0)
        t_replay = (time.perf_counter() - t0) / 3
        t0 = time.perf_counter()
        ident = identify([log], base, params, workers=args.workers, progress=print)
        t_id = time.perf_counter() - t0
    target = 120 if len(params) <= 6 else 300
    print(f"log ({args.case}): {log.duration:g} s, {log.n} samples, {prob.n_segments} segments")
    print(f"baseline: one replay of the log {t_replay:.3f} s, one closed-loop simulation "
          f"{t_sim:.3f} s")  # fmt: skip
    print(f"identify ({len(params)} parameters): {t_id:.1f} s, {ident.iterations} iterations, "
          f"{ident.evaluations:.0f} replays of the log; {t_id / t_replay:.0f}x one replay, "
          f"{t_id / t_sim:.0f}x one simulation; target <= {target} s: "
          f"{'met' if t_id <= target else 'NOT met'}; load average after: {load()}")  # fmt: skip
    print(f"{'parameter':22s} {'truth':>11s} {'identified':>11s} {'error':>8s}  95 % robust")
    for r in ident.params:
        true = values.get(r.name, getattr(truth.plant, r.name, float("nan")))
        flag = "" if r.identifiable else "NOT identifiable (base kept)"
        err = 100 * (r.estimate / true - 1) if true else float("nan")
        hold = "holds" if r.ci95_robust[0] <= true <= r.ci95_robust[1] else "MISSES"
        print(f"{r.name:22s} {true:11.4g} {r.value:11.4g} {err:+7.2f}%  "
              f"[{r.ci95_robust[0]:.5g}, {r.ci95_robust[1]:.5g}] {hold} {flag}")  # fmt: skip
    print(f"fit: {ident.fit['fit_percent']:.2f} %; adequacy: {ident.adequacy.message()}")


if __name__ == "__main__":
    main()
