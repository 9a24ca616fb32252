"""Benchmark of ``ehakit identify``: 6 parameters from a 60-s closed-loop log.

    python benchmarks/identify.py [--duration 60] [--params Ct,Ba,Af,air_fraction,Dp,Ja]

A hidden truth rig (the air-friction rig with the six values changed by 3-50 %, encoder noise
0.3 mrad, pressure sensors with 20 kPa noise) runs PID on a multisine from
``ehakit excite``; the log is identified from the air-friction rig. Prints the wall time of the
identification (target: <= 120 s on the 2-core machine), the number of replays of the
log it took, and its ratio to two baselines measured in the same run: one replay of the
whole log (the unit of work) and one closed-loop simulation of it. Also prints the
recovered values beside the truth. Wall-clock numbers depend on the machine's load: they
are printed, never asserted.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import ehakit as ek
from ehakit.ident.excite import Design, design
from ehakit.ident.fit import build_problem, initial_states
from ehakit.ident.logs import Log
from ehakit.ident.pipeline import identify
from ehakit.ident.space import parse_params

BASE = "air-friction-rig"  # Table 1 + entrained air + friction ±20 %: the search's start
TRUTH = {
    "plant.Ct": 3.0e-12,
    "plant.Ba": 6.0,
    "plant.Af": 14.5,
    "plant.air_fraction": 0.003,
    "plant.Dp": 1.25 * 0.1544e-7,
    "plant.Ja": 0.32,
    "sensor.noise_std": 3e-4,
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--params", default="Ct,Ba,Af,air_fraction,Dp,Ja")
    ap.add_argument("--workers", type=int, default=None)
    args = ap.parse_args()
    base = ek.load_rig(BASE)
    truth = base.with_overrides(TRUTH)
    scen = design(Design(duration=args.duration, f_min=max(0.05, 2.0 / args.duration)), base)
    ctrl = ek.make_controller("pid")
    ek.simulate(ctrl, scen, truth, seed=1)  # compile / load the kernels
    t0 = time.perf_counter()
    res = ek.simulate(ctrl, scen, truth, seed=1)
    t_sim = time.perf_counter() - t0
    rng = np.random.default_rng(5)
    n = len(res["t"])
    noisy = [res[c] + rng.normal(0.0, 2e4, n) for c in ("p1", "p2")]
    log = Log("synthetic-60s", res["t"], res["u"], res["y"], *noisy)
    params = parse_params(args.params)
    prob = build_problem([log], base, params, 0.2, args.workers)
    pvec = prob.plant_vector(np.log([p.start(base) for p in params]))
    x0 = initial_states(prob, pvec)
    prob.replay(pvec, x0)
    t0 = time.perf_counter()
    for _ in range(3):
        prob.replay(pvec, x0)
    t_replay = (time.perf_counter() - t0) / 3
    t0 = time.perf_counter()
    ident = identify([log], base, params, workers=args.workers, progress=print)
    t_id = time.perf_counter() - t0
    load = os.getloadavg()[0]
    print(f"log: {args.duration:g} s, {n} samples, {prob.n_segments} segments; "
          f"machine load average {load:.1f} on {os.cpu_count()} cores")  # fmt: skip
    print(f"baseline: one replay of the log {t_replay:.3f} s, one closed-loop simulation "
          f"{t_sim:.3f} s")  # fmt: skip
    print(f"identify ({len(params)} parameters): {t_id:.1f} s, {ident.iterations} iterations, "
          f"{ident.evaluations} replays = {t_id / t_replay:.0f}x one replay, "
          f"{t_id / t_sim:.0f}x one simulation; target <= 120 s: "
          f"{'met' if t_id <= 120 else 'NOT met'}")  # fmt: skip
    print(f"{'parameter':22s} {'truth':>11s} {'identified':>11s} {'error':>8s}  95 % interval")
    for r in ident.params:
        true = getattr(truth.plant, r.name)
        flag = "" if r.identifiable else "NOT identifiable"
        err = 100 * (r.value / true - 1)
        print(f"{r.name:22s} {true:11.4g} {r.value:11.4g} {err:+7.2f}%  "
              f"[{r.ci95[0]:.5g}, {r.ci95[1]:.5g}] {flag}")  # fmt: skip
    print(f"fit: {ident.fit['fit_percent']:.2f} %, angle RMSE {ident.fit['rmse_deg']:.4f} deg")


if __name__ == "__main__":
    main()
