"""What the plug-in door costs: user controllers against built-ins, and against the old code.

Run with ``python benchmarks/plugins.py [--main PYTHON] [--quick] [--out FILE]``. All
figures are ratios measured in the same run (the machine may be shared):

* **user vs built-in**: a copy of ESMOBC's step, defined in this file and registered as a
  plug-in (``user-esmobc``), against the built-in ESMOBC: same arithmetic, so any
  difference is the cost of being a plug-in, which includes numba's bounds check on every
  index of a plug-in's step (``unchecked``: the same copy compiled without it, to show the
  check's own share). Single warm fast-light runs and a batch.
* **compile**: a fresh controller file compiled in a new process (cold), then loaded in
  another new process (cached).
* **plain Python**: the same P + feed-forward law as a compiled step and as an
  ``ek.PythonController``.
* **built-ins vs before the door** (``--main PYTHON``: an interpreter whose ``ehakit`` is
  the code before the step interface): the same single runs and the 1000-run fast-light
  batch of ``benchmarks/run.py``'s pinned loop (ESMOBC with ten ESMO steps on the
  pre-issue-15 default rig, identical in both codes), alternating between the two
  interpreters so that both see the same load.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numba
import numpy as np

import ehakit as ek
from ehakit.control.base import ULIM
from ehakit.control.esmobc import A1F, A2F, ESMOBC, K1, K2, K3, OMEGA, PRINTED, STARTED, T1, T2
from ehakit.control.interface import STEP_SIGNATURE
from ehakit.model import f1, f2, g2
from ehakit.sim.batch import RunSpec, simulate_batch

HERE = Path(__file__).parent


def user_esmobc_step(c, m, cs, xh, truth, y, r, rd, rdd, ts, v):
    """A verbatim copy of ehakit.control.esmobc.esmobc_step, as a user would write it."""
    w = c[OMEGA]
    e1 = y - r
    a1 = -c[K1] * e1 + rd - v
    if cs[STARTED] < 0.5:
        cs[A1F] = a1
    da1f = (a1 - cs[A1F]) / c[T1]
    e2 = xh[1] - cs[A1F]
    a2 = -c[K2] * e2 - e1 - f1(m, xh[1]) + da1f - 3.0 * w * v
    if cs[STARTED] < 0.5:
        cs[A2F] = a2
        cs[STARTED] = 1.0
    da2f = (a2 - cs[A2F]) / c[T2]
    e3 = xh[2] - cs[A2F]
    numerator = -c[K3] * e3 - e2 - f2(m, y, xh[1], xh[2]) - xh[3] - 3.0 * w * w * v
    if c[PRINTED] < 0.5:
        numerator += da2f
    u = numerator / g2(m, y)
    cs[A1F] += ts * da1f
    cs[A2F] += ts * da2f
    lim = c[ULIM]
    return min(max(u, -lim), lim)


@dataclass(frozen=True)
class UserESMOBC(ESMOBC):
    """ESMOBC's law as a plug-in (benchmark); compiled with the bounds check, as every
    plug-in is."""

    name: ClassVar[str] = "user-esmobc"
    step = staticmethod(user_esmobc_step)


@functools.cache
def _unchecked_step():
    # The same step without the bounds check (uncached: numba's cache key ignores the flag).
    return numba.njit(STEP_SIGNATURE, nogil=True, error_model="numpy", boundscheck=False)(
        user_esmobc_step
    )


@dataclass(frozen=True)
class UncheckedESMOBC(ESMOBC):
    """The plug-in copy compiled without the bounds check: isolates what the check costs."""

    name: ClassVar[str] = "user-esmobc-unchecked"

    @classmethod
    def compiled_step(cls):
        return _unchecked_step()


def _pff_step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    u = settings[1] * (r - y) + settings[2] * rd
    return min(max(u, -settings[0]), settings[0])


@dataclass(frozen=True)
class CompiledPFF(ek.Controller):
    """P + feed-forward, compiled (benchmark)."""

    name: ClassVar[str] = "bench-pff"
    step = staticmethod(_pff_step)
    observer: ek.Observer | None = None
    Kp: float = 2.25e3
    Kv: float = 115.0


@dataclass(frozen=True)
class PythonPFF(ek.PythonController):
    """P + feed-forward, plain Python (benchmark)."""

    name: ClassVar[str] = "bench-pff-py"
    Kp: float = 2.25e3
    Kv: float = 115.0

    def init(self, y0):
        return None

    def update(self, state, y, ref, ts, truth=None):
        u = self.Kp * (ref[0] - y) + self.Kv * ref[1]
        return min(max(u, -self.u_limit), self.u_limit), state


def _median_time(fn, repeats: int) -> float:
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls)


# The part that also runs under the old code (--main): only the public API of both.
COMMON = """
import json, sys, time, statistics
import numpy as np
import ehakit as ek
from ehakit.sim.batch import RunSpec, simulate_batch

def the_rig():
    # benchmarks/run.py's pinned loop, the same in both codes: the pre-issue-15 default rig
    # (named air-friction-rig since; identical values) and ESMOBC with ten ESMO steps.
    try:
        return ek.load_rig("air-friction-rig")
    except Exception:  # the code before issue 15, where it was the default rig
        return ek.load_rig()

def the_controller():
    return ek.make_controller("esmobc", **{{"observer.substeps": 10}})

def mc_runs(n, duration, seed=0):  # benchmarks/run.py's batch: +-20 % in 5 parameters
    rig = the_rig()
    scen = ek.load_scenario("fast-light")
    ctrl = the_controller()
    rng = np.random.default_rng(seed)
    names = ("beta", "Ct", "Ba", "Af", "Ja")
    runs = []
    for i in range(n):
        f = rng.uniform(0.8, 1.2, len(names))
        over = {{f"plant.{{k}}": getattr(rig.plant, k) * v for k, v in zip(names, f)}}
        runs.append(RunSpec(ctrl, scen, rig.with_overrides(over), seed=i))
    return runs

def med(fn, n):
    w = []
    for _ in range(n):
        t0 = time.perf_counter(); fn(); w.append(time.perf_counter() - t0)
    return statistics.median(w)

rig = the_rig()
scen = ek.load_scenario("fast-light")
ctrl = the_controller()
ek.simulate(ctrl, scen, rig)
out = {{"single_s": med(lambda: ek.simulate(ctrl, scen, rig), {repeats})}}
runs = mc_runs({batch}, scen.duration)
simulate_batch(runs[:16])
t0 = time.perf_counter(); simulate_batch(runs); out["batch_s"] = time.perf_counter() - t0
print(json.dumps(out))
"""


def builtins_against(python: str, rounds: int, repeats: int, batch: int) -> dict:
    """Single-run and batch wall times of the built-in ESMOBC here and under ``python``,
    alternating rounds; medians over rounds."""
    code = COMMON.format(repeats=repeats, batch=batch)
    here, there = [], []
    for _ in range(rounds):
        for who, sink in ((sys.executable, here), (python, there)):
            proc = subprocess.run([who, "-c", code], capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"{who}: {proc.stderr[-2000:]}")
            sink.append(json.loads(proc.stdout.strip().splitlines()[-1]))
    med = {k: statistics.median(r[k] for r in here) for k in here[0]}
    old = {k: statistics.median(r[k] for r in there) for k in there[0]}
    return {
        "now": med,
        "before": old,
        "single_ratio": med["single_s"] / old["single_s"],
        "batch_ratio": med["batch_s"] / old["batch_s"],
        "batch_runs": batch,
    }


def user_vs_builtin(repeats: int, batch: int) -> dict:
    """Same arithmetic as a plug-in and as the built-in: single runs and a batch."""
    rig = ek.load_rig()
    scen = ek.load_scenario("fast-light")
    ctrls = {"user": UserESMOBC(), "unchecked": UncheckedESMOBC(),
             "builtin": ek.make_controller("esmobc")}  # fmt: skip
    reference = ek.simulate(ctrls["builtin"], scen, rig).log
    for k in ("user", "unchecked"):
        np.testing.assert_array_equal(ek.simulate(ctrls[k], scen, rig).log, reference)
    names = list(ctrls)
    singles: dict[str, list] = {k: [] for k in names}
    for i in range(repeats):  # interleaved, order rotating, so all see the same load
        for k in names[i % 3 :] + names[: i % 3]:
            singles[k].append(_median_time(lambda k=k: ek.simulate(ctrls[k], scen, rig), 1))
    short = scen.with_overrides({"duration": 2.0, "eval_window": 1.0})
    runs = {k: [RunSpec(c, short, rig, seed=i) for i in range(batch)] for k, c in ctrls.items()}
    batches: dict[str, list] = {k: [] for k in names}
    for i in range(max(3, repeats)):
        for k in names[i % 3 :] + names[: i % 3]:
            batches[k].append(_median_time(lambda k=k: simulate_batch(runs[k]), 1))
    s = {k: statistics.median(v) for k, v in singles.items()}
    b = {k: statistics.median(v) for k, v in batches.items()}
    # Best of the interleaved repeats: the least disturbed by other jobs on the machine.
    s_min = {k: min(v) for k, v in singles.items()}
    b_min = {k: min(v) for k, v in batches.items()}
    return {
        "single_s": s,
        "single_ratio": s["user"] / s["builtin"],
        "single_ratio_best": s_min["user"] / s_min["builtin"],
        "single_check_ratio": s["user"] / s["unchecked"],
        "batch_s": b,
        "batch_runs": batch,
        "batch_ratio": b["user"] / b["builtin"],
        "batch_ratio_best": b_min["user"] / b_min["builtin"],
        "batch_check_ratio": b["user"] / b["unchecked"],
    }


FRESH = """
from dataclasses import dataclass
from typing import ClassVar
import ehakit as ek

def step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    u = settings[1] * (r - y) + settings[2] * (rd - estimate[1]) + settings[3] * rd + {salt}
    memory[0] = u
    return min(max(u, -settings[0]), settings[0])

@dataclass(frozen=True)
class Fresh(ek.Controller):
    name: ClassVar[str] = "fresh"
    memory_size: ClassVar[int] = 1
    uses_observer: ClassVar[str] = "esmo"
    step = staticmethod(step)
    Kp: float = 2.25e3
    Kd: float = 11.5
    Kv: float = 115.0
"""
TIME_COMPILE = """
import time, ehakit as ek
ctrl = ek.make_controller({target!r})
ek.simulate(ek.make_controller("esmobc"), "fast-light")  # kernels loaded, not timed
t0 = time.perf_counter()
ctrl.compiled_step()
t1 = time.perf_counter()
ek.simulate(ctrl, "fast-light")
print(t1 - t0)
"""


def compile_costs() -> dict:
    """Cold compile of a never-seen controller file, then its load in a new process."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fresh_controller.py"
        path.write_text(FRESH.format(salt=f"0.0 * {time.time_ns()}"))
        code = TIME_COMPILE.format(target=f"{path}:Fresh")
        walls = []
        for _ in range(2):
            proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(proc.stderr[-2000:])
            walls.append(float(proc.stdout.strip().splitlines()[-1]))
    return {"cold_s": walls[0], "cached_s": walls[1]}


def python_fallback(repeats: int) -> dict:
    """The same law compiled and in plain Python, one fast-light run."""
    rig = ek.load_rig()
    scen = ek.load_scenario("fast-light")
    ek.simulate(CompiledPFF(), scen, rig)
    compiled = _median_time(lambda: ek.simulate(CompiledPFF(), scen, rig), repeats)
    python = _median_time(lambda: ek.simulate(PythonPFF(), scen, rig), max(1, repeats // 2))
    return {"compiled_s": compiled, "python_s": python, "ratio": python / compiled}


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--main", help="python of the pre-plug-in code, for the built-in ratio")
    parser.add_argument("--quick", action="store_true", help="fewer repeats, smaller batches")
    parser.add_argument("--out", type=Path, default=HERE / "plugins.json")
    args = parser.parse_args(argv)
    rep, batch = (3, 32) if args.quick else (7, 128)
    result = {
        "machine": f"{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at start",
        "user_vs_builtin": user_vs_builtin(rep, batch),
        "compile": compile_costs(),
        "python_fallback": python_fallback(rep),
    }
    if args.main:
        result["builtins_vs_before"] = builtins_against(
            args.main, rounds=1 if args.quick else 2, repeats=rep, batch=100 if args.quick else 1000
        )
    result["load_average_end"] = os.getloadavg()[0]
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    main()
