"""ehakit against the tools a control engineer would otherwise use, side by side in one run.

    python benchmarks/run.py            # the full suite (make bench), 2-3 minutes
    python benchmarks/run.py --quick    # short spans and a small batch, for CI (~40 s)

Every row simulates the same closed loop: ESMOBC with its ESMO on the default rig's truth
plant, 1 kHz, the slow-light scenario (40 s). Rows (benchmarks/peers.py writes each peer):

* ``ehakit``: one warm :func:`ehakit.simulate` (best of 5);
* ``python-loop``: the same step functions as plain Python (NUMBA_DISABLE_JIT=1, in a
  subprocess), over a shorter span, extrapolated to 40 s;
* ``scipy-odeint``: the hand-written loop with ``odeint`` (Fortran LSODA) over each sample
  period on the plant's right-hand side: scipy's fastest form;
* ``scipy-lsoda`` / ``scipy-radau``: the same loop with ``solve_ivp``;
* ``python-control-dt-numba`` / ``python-control-dt``: python-control's all-discrete form,
  one ``input_output_response`` over an ``interconnect`` of the plant as a discrete-time
  ``nlsys`` (its update runs the RK4 substeps, compiled / in NumPy) and the controller as
  a discrete ``nlsys``; ``python-control-flat-numba``: the whole loop as one discrete
  ``nlsys`` calling the compiled controller and hold (a Python loop over compiled parts);
* ``python-control-ivp``: ``input_output_response`` on a continuous-time plant, one call
  per sample from Python (the first attempt);
* ``bdsim`` if installed.

Slow rows run a shorter span, extrapolated to 40 s. Every row is warmed once (a few
samples) and timed as the best of its repeats, so a busy machine inflates it less.
The peers call ehakit's compiled controller and plant right-hand side, so what differs is
the integrator and the loop. Each row gives its wall time for 40 s simulated, its ratio to
the ehakit row of the same run, and the largest angle difference from ehakit's own log and
from a reference run (the same loop with 10x the RK4 substeps, h = 10 us) over the first
second (or its span if shorter): the loop is sensitive, and any two integrators drift
apart after a few seconds.
The batch line is 1000 fast-light runs with beta, Ct, Ba, Af, Ja drawn within ±20 %; the
floor line is the arithmetic floor of benchmarks/floor.py. Results go to
benchmarks/results.json.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import math
import os
import platform
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import ehakit as ek  # noqa: E402
import floor as floor_mod  # noqa: E402
import peers  # noqa: E402
from ehakit.params.presets import DEFAULT_RIG  # noqa: E402
from ehakit.sim.batch import RunSpec, simulate_batch  # noqa: E402
from ehakit.sim.run import prepare  # noqa: E402

SCENARIO = "slow-light"
#: The loop every row runs: the rig and ESMO that docs/benchmarks.md was measured with (the
#: defaults before issue 15), fixed so that rows stay comparable. On today's default rig
#: (table1-low-leak) ESMOBC's command is a relay between the pump limits, and two correct
#: integrators part by 0.6 deg within the accuracy span.
BENCH_RIG = "air-friction-rig"
BENCH_CONTROLLER = {"observer.substeps": 10}
FULL_SPAN = 40.0
# The closed loop is sensitive: any two integrators (even RK4 at 10 and 100 substeps) agree
# to 1e-7 deg over the first second and drift apart to ~0.25 deg by 5 s. Angles are
# therefore compared over at most the first ACC_SPAN seconds of each row's run.
ACC_SPAN = 1.0
# Peer tolerances: rtol, and atol as a multiple of each state's scale (peers.STATE_SCALE).
RTOL, ATOL = 1e-8, 1e-8
MODES = {
    # span [s] simulated per peer (wall time extrapolated to 40 s) and repeats.
    "full": {
        "ehakit": (40.0, 5),
        "python-loop": (1.0, 3),
        "scipy-odeint": (10.0, 3),
        "scipy-lsoda": (4.0, 3),
        "scipy-radau": (2.0, 3),
        "python-control-flat-numba": (10.0, 3),
        "python-control-dt-numba": (10.0, 3),
        "python-control-dt": (10.0, 3),
        "python-control-ivp": (1.0, 3),
        "bdsim": (0.5, 1),
        "batch_runs": 1000,
        "batch_duration": 10.0,
        "batch_repeats": 3,
        "loop_runs": 40,
    },
    "quick": {
        "ehakit": (40.0, 3),
        "python-loop": (0.05, 1),
        "scipy-odeint": (0.2, 1),
        "scipy-lsoda": (0.2, 1),
        "scipy-radau": (0.1, 1),
        "python-control-flat-numba": (0.2, 1),
        "python-control-dt-numba": (0.2, 1),
        "python-control-dt": (0.1, 1),
        "python-control-ivp": (0.05, 1),
        "bdsim": (0.05, 1),
        "batch_runs": 64,
        "batch_duration": 2.0,
        "batch_repeats": 1,
        "loop_runs": 8,
    },
}


def machine() -> str:
    """One line: CPU model, cores, OS, Python, numba, load average at start."""
    model = platform.processor() or "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    import numba

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (
        f"{model}, {os.cpu_count()} cores, {platform.system()} {platform.release()}, "
        f"Python {platform.python_version()}, numba {numba.__version__}, "
        f"load average {load:.2f} at start"
    )


def _scenario(span: float, duration: float = FULL_SPAN):
    scen = ek.load_scenario(SCENARIO)
    if span < duration:
        scen = scen.with_overrides({"duration": span, "eval_window": span})
    return scen


# Samples of the untimed warm-up call of each peer row (loads compiled code from the cache).
WARM_SPAN = 0.005


def _timed(fn, repeats: int):
    """Best wall time [s] of ``repeats`` calls, and the last call's result."""
    walls, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        walls.append(time.perf_counter() - t)
    return min(walls), out


def bench_controller():
    """ESMOBC with the paper's gains and the benchmark's ESMO (:data:`BENCH_CONTROLLER`)."""
    return ek.make_controller("esmobc", **BENCH_CONTROLLER)


def reference_theta(rig) -> np.ndarray:
    """theta [rad] of the reference run: the same loop with 10x the RK4 substeps."""
    fine = rig.with_overrides({"timing.substeps": 10 * rig.timing.substeps})
    return ek.simulate(bench_controller(), SCENARIO, fine)["theta"]


def _python_loop(span: float, repeats: int) -> tuple[float, np.ndarray]:
    code = textwrap.dedent(
        f"""
        import json, time
        import ehakit as ek
        scen = ek.load_scenario({SCENARIO!r}).with_overrides(
            {{"duration": {span!r}, "eval_window": {span!r}}})
        ctrl = ek.make_controller("esmobc", **{BENCH_CONTROLLER!r})
        rig = ek.load_rig({BENCH_RIG!r})
        ek.simulate(ctrl, scen.with_overrides(
            {{"duration": {WARM_SPAN!r}, "eval_window": {WARM_SPAN!r}}}), rig)
        walls = []
        for _ in range({repeats}):
            t = time.perf_counter()
            r = ek.simulate(ctrl, scen, rig)
            walls.append(time.perf_counter() - t)
        print(json.dumps({{"walls": walls, "theta": r["theta"].tolist()}}))
        """
    )
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    )
    data = json.loads(out.stdout.strip().splitlines()[-1])
    return min(data["walls"]), np.array(data["theta"])


def _peers(rtol: float, atol: float) -> list[tuple[str, object, str]]:
    """(row name, loop function of LoopInputs returning theta, note) for every peer row."""
    tol = f"rtol={rtol:g}, atol={atol:g}*scale"
    return [
        (
            "scipy-odeint",
            lambda i: peers.odeint_loop(i, rtol, atol),
            f"odeint (ODEPACK LSODA, {tol}) per 1 ms sample on the compiled plant RHS",
        ),
        (
            "scipy-lsoda",
            lambda i: peers.scipy_loop(i, "LSODA", rtol, atol),
            f"solve_ivp(LSODA, {tol}) per 1 ms sample on the compiled plant RHS",
        ),
        (
            "scipy-radau",
            lambda i: peers.scipy_loop(i, "Radau", rtol, atol),
            f"solve_ivp(Radau, {tol}) per 1 ms sample on the compiled plant RHS",
        ),
        (
            "python-control-flat-numba",
            lambda i: peers.control_dt_loop(i, compiled_hold=True, flat=True),
            "one input_output_response over a single discrete nlsys whose update calls the "
            "controller sample and a compiled RK4 hold (python-control only drives the loop)",
        ),
        (
            "python-control-dt-numba",
            lambda i: peers.control_dt_loop(i, compiled_hold=True),
            "one input_output_response over interconnect(discrete nlsys plant whose update "
            "calls a compiled RK4 hold, discrete nlsys controller)",
        ),
        (
            "python-control-dt",
            lambda i: peers.control_dt_loop(i, compiled_hold=False),
            "one input_output_response over interconnect(discrete nlsys plant whose update "
            "runs the RK4 substeps in NumPy on the compiled RHS, discrete nlsys controller)",
        ),
        (
            "python-control-ivp",
            lambda i: peers.control_loop(i, rtol, atol, "LSODA"),
            "input_output_response(continuous nlsys plant, solve_ivp_method=LSODA, "
            f"{tol}) called once per 1 ms sample from Python",
        ),
    ]


def peer_rows(mode: dict, rig, ref_theta: np.ndarray, only: set[str] | None) -> list[dict]:
    """Time every peer over its span; wall_s is extrapolated to the full 40 s."""
    ctrl = bench_controller()
    rows = []
    ts = rig.timing.sample_time
    n_acc = round(ACC_SPAN / ts)
    ehakit_theta = None

    def add(name, span, repeats, wall, theta, note):
        n = min(len(theta), n_acc)
        diff = float(np.degrees(np.max(np.abs(theta[:n] - ref_theta[:n]))))
        own = float(np.degrees(np.max(np.abs(theta[:n] - ehakit_theta[:n]))))
        if span < FULL_SPAN:
            note += f"; {span:g} s simulated, time x{FULL_SPAN / span:g}"
        rows.append(
            {
                "name": name,
                "wall_s": wall * FULL_SPAN / span,
                "span_s": span,
                "repeats": repeats,
                "max_angle_diff_deg": diff,
                "max_angle_diff_vs_ehakit_deg": own,
                "diff_span_s": n * ts,
                "note": note,
            }
        )
        print(f"  {name:24s} {wall * FULL_SPAN / span:10.3f} s  (span {span:g} s)", flush=True)

    def wanted(name):
        return only is None or name in only

    span, rep = mode["ehakit"]
    scen = _scenario(span)
    ek.simulate(ctrl, scen, rig)  # warm: load the compiled kernels
    wall, res = _timed(lambda: ek.simulate(ctrl, scen, rig), rep)
    ehakit_theta = res["theta"]
    add("ehakit", span, rep, wall, ehakit_theta, "ek.simulate, warm cache, single thread")

    if wanted("python-loop"):
        span, rep = mode["python-loop"]
        wall, theta = _python_loop(span, rep)
        add("python-loop", span, rep, wall, theta, "ek.simulate with NUMBA_DISABLE_JIT=1")
    warm = prepare(ctrl, _scenario(WARM_SPAN), rig)
    for name, loop, note in _peers(RTOL, ATOL):
        if not wanted(name):
            continue
        span, rep = mode[name]
        inputs = prepare(ctrl, _scenario(span), rig)
        loop(warm)
        wall, theta = _timed(lambda f=loop, i=inputs: f(i), rep)
        add(name, span, rep, wall, theta, note)
    if wanted("bdsim") and peers.bdsim_available():
        span, rep = mode["bdsim"]
        inputs = prepare(ctrl, _scenario(span), rig)
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # bdsim reports every run
                peers.bdsim_loop(warm, RTOL, ATOL)
                wall, theta = _timed(lambda: peers.bdsim_loop(inputs, RTOL, ATOL), rep)
            add(
                "bdsim",
                span,
                rep,
                wall,
                theta,
                "bdsim diagram, clocked controller + continuous plant block (LSODA)",
            )
        except Exception as exc:  # an optional peer must not sink the suite
            print(f"  bdsim failed: {exc!r}")
    base = rows[0]["wall_s"]
    for row in rows:
        row["ratio_to_ehakit"] = row["wall_s"] / base
    return rows


def hold_step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    """A command that is always zero: no arithmetic, so a batch of it costs the plant."""
    return 0.0


@dataclass(frozen=True)
class Hold(ek.Controller):
    """The batch's floor: no law and no observer, the same runs and plant."""

    name: ClassVar[str] = "bench-hold"
    step = staticmethod(hold_step)
    observer: ek.Observer | None = None


def mc_runs(n: int, duration: float, seed: int = 0, ctrl=None, rig_name=BENCH_RIG) -> list[RunSpec]:
    """Monte Carlo: beta, Ct, Ba, Af, Ja each uniform within ±20 % of the rig."""
    rig = ek.load_rig(rig_name)
    scen = ek.load_scenario("fast-light")
    if duration < scen.duration:
        scen = scen.with_overrides({"duration": duration, "eval_window": min(2.0, duration)})
    ctrl = ctrl or bench_controller()
    rng = np.random.default_rng(seed)
    names = ("beta", "Ct", "Ba", "Af", "Ja")
    runs = []
    for i in range(n):
        f = rng.uniform(0.8, 1.2, len(names))
        over = {f"plant.{k}": getattr(rig.plant, k) * v for k, v in zip(names, f, strict=True)}
        runs.append(RunSpec(ctrl, scen, rig.with_overrides(over), seed=i))
    return runs


#: The batch line's variants, all on the same drawn plants: the benchmark's pinned loop,
#: ESMOBC with its defaults on the default rig, and the floor (the plant alone: a
#: controller that computes nothing, no observer) on both rigs.
BATCH_VARIANTS = {
    "pinned": (lambda: bench_controller(), BENCH_RIG),
    "default": (lambda: ek.make_controller("esmobc"), DEFAULT_RIG),
    "plant-only": (lambda: Hold(), BENCH_RIG),
}


def _timed_batch(runs: list[RunSpec], repeats: int) -> tuple[float, float, object]:
    """Best wall time [s] of ``repeats`` batches, its CPU time [s] and its table."""
    best = (math.inf, math.inf, None)
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        table = simulate_batch(runs).table
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if wall < best[0]:
            best = (wall, cpu, table)
    return best


def batch_line(mode: dict) -> dict:
    """Throughput of simulate_batch vs a loop of single simulate calls, same runs; and the
    same drawn plants with ESMOBC's defaults and with no controller at all (the floor)."""
    variants = {}
    for name, (make, rig_name) in BATCH_VARIANTS.items():
        runs = mc_runs(mode["batch_runs"], mode["batch_duration"], ctrl=make(), rig_name=rig_name)
        simulate_batch(runs[:16])  # warm
        wall, cpu, table = _timed_batch(runs, mode["batch_repeats"])
        variants[name] = {"wall_s": wall, "cpu_s": cpu, "diverged": int(table["diverged"].sum())}
    runs = mc_runs(mode["batch_runs"], mode["batch_duration"])
    wall, cpu = variants["pinned"]["wall_s"], variants["pinned"]["cpu_s"]
    m = min(mode["loop_runs"], len(runs))
    t, c = time.perf_counter(), time.process_time()
    for r in runs[:m]:
        ek.simulate(r.controller, r.scenario, r.rig, r.seed)
    loop_wall, loop_cpu = time.perf_counter() - t, time.process_time() - c
    floor = variants["plant-only"]["wall_s"]
    for v in variants.values():
        v["over_plant_only"] = v["wall_s"] / floor
    return {
        "runs": len(runs),
        "simulated_s_per_run": runs[0].scenario.duration,
        "wall_s": wall,
        "runs_per_s": len(runs) / wall,
        "loop_runs_per_s": m / loop_wall,
        "speedup": (len(runs) / wall) / (m / loop_wall),
        # CPU seconds per run (all threads): what the lane layout saves per core, whatever
        # share of the cores a busy machine leaves the batch.
        "cpu_s_per_run": cpu / len(runs),
        "loop_cpu_s_per_run": loop_cpu / m,
        "diverged": variants["pinned"]["diverged"],
        "variants": variants,
        "note": (
            f"simulate_batch on all cores (best of {mode['batch_repeats']}) vs ek.simulate "
            f"in a loop ({m} runs timed); variants: {', '.join(variants)}"
        ),
    }


def floor_line(ehakit_wall: float, batch: dict, rig) -> dict:
    """The arithmetic floor of one slow-light run and of one batch run (per core)."""
    vec = floor_mod.unit_costs()
    try:
        scalar = floor_mod.scalar_unit_costs()
    except (subprocess.CalledProcessError, ValueError) as exc:
        print(f"  scalar unit costs failed ({exc!r}); using vectorised ones")
        scalar = vec
    ts, sub = rig.timing.sample_time, int(rig.timing.substeps)
    single = floor_mod.floor(round(FULL_SPAN / ts), sub, scalar)
    n_batch = round(batch["simulated_s_per_run"] / ts)
    per_lane = floor_mod.floor(n_batch, sub, vec)
    cores = os.cpu_count() or 1
    batch_floor = per_lane["per_run_s"] / cores
    batch_actual = 1.0 / batch["runs_per_s"]
    return {
        "per_run_s": single["per_run_s"],
        "ehakit_over_floor": ehakit_wall / single["per_run_s"],
        "batch_per_run_s": batch_floor,
        "batch_over_floor": batch_actual / batch_floor,
        "rk4_substep_s": single["rk4_substep_s"],
        "control_step_s": single["control_step_s"],
        "counts_rhs": single["counts_rhs"],
        "counts_rk4_substep": single["counts_rk4_substep"],
        "counts_control_step": single["counts_control_step"],
        "unit_costs_scalar_s": scalar,
        "unit_costs_vector_s": vec,
        "note": (
            "counts x measured unit costs: RK4 counts from the compiled RHS's LLVM IR, "
            "controller counts by hand; single run with scalar unit costs (vectorisers off), "
            f"batch per run with vectorised costs over {cores} cores (the controller's libm "
            "tanh and sin never vectorise)"
        ),
    }


def print_table(result: dict) -> None:
    print()
    print(f"machine: {result['machine']}")
    print(f"closed loop: ESMOBC + ESMO, default rig, {SCENARIO}, 1 kHz, {FULL_SPAN:g} s")
    print(
        f"{'name':24s} {'wall_s':>10s} {'ratio':>9s} {'max|dθ| deg':>12s} {'vs ehakit':>10s}  note"
    )
    for r in result["rows"]:
        print(
            f"{r['name']:24s} {r['wall_s']:10.3f} {r['ratio_to_ehakit']:9.1f} "
            f"{r['max_angle_diff_deg']:12.2e} {r['max_angle_diff_vs_ehakit_deg']:10.2e}  "
            f"{r['note']}"
        )
    b = result["batch"]
    print(
        f"batch: {b['runs']} x fast-light ({b['simulated_s_per_run']:g} s): {b['wall_s']:.2f} s "
        f"wall, {b['runs_per_s']:.1f} runs/s vs {b['loop_runs_per_s']:.1f} runs/s in a loop "
        f"({b['speedup']:.1f}x), {b['diverged']} diverged; CPU per run "
        f"{b['cpu_s_per_run'] * 1e3:.1f} ms vs {b['loop_cpu_s_per_run'] * 1e3:.1f} ms"
    )
    for name, v in b["variants"].items():
        print(
            f"  {name:10s} {v['wall_s']:6.2f} s wall ({v['over_plant_only']:.2f}x the plant "
            f"alone), CPU {v['cpu_s']:.2f} s, {v['diverged']} diverged"
        )
    f = result["floor"]
    print(
        f"floor: single run {f['per_run_s']:.4f} s (ehakit {f['ehakit_over_floor']:.2f}x), "
        f"RK4 substep {f['rk4_substep_s'] * 1e9:.0f} ns, control step "
        f"{f['control_step_s'] * 1e9:.0f} ns; batch run {f['batch_per_run_s'] * 1e3:.2f} ms "
        f"(batch {f['batch_over_floor']:.2f}x)"
    )
    print(f"  counts per RHS {f['counts_rhs']}, per control step {f['counts_control_step']}")


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short spans and a small batch (CI)")
    ap.add_argument("--out", type=Path, default=HERE / "results.json")
    ap.add_argument("--only", nargs="*", help="peer rows to run (ehakit always runs)")
    args = ap.parse_args(argv)
    mode = MODES["quick" if args.quick else "full"]
    rig = ek.load_rig(BENCH_RIG)
    result = {"machine": machine(), "mode": "quick" if args.quick else "full"}
    print(f"machine: {result['machine']}", flush=True)
    print("reference run (RK4, 10x substeps) ...", flush=True)
    ref = reference_theta(rig)
    print("rows ...", flush=True)
    result["rows"] = peer_rows(mode, rig, ref, set(args.only) if args.only else None)
    print("batch ...", flush=True)
    result["batch"] = batch_line(mode)
    print("floor ...", flush=True)
    result["floor"] = floor_line(result["rows"][0]["wall_s"], result["batch"], rig)
    result["tolerances"] = {"rtol": RTOL, "atol_times_state_scale": ATOL}
    args.out.write_text(json.dumps(result, indent=2, default=_json_default) + "\n")
    print_table(result)
    print(f"\nwrote {args.out}")
    return result


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and math.isnan(obj):
        return None
    raise TypeError(type(obj))


if __name__ == "__main__":
    main()
