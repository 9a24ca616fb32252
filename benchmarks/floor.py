"""The arithmetic floor: what the loop's arithmetic alone costs on this CPU.

Counts per RK4 substep come from the compiled plant right-hand side itself: the optimised
LLVM IR of ``rhs`` (ideal motor, the default rig) is scanned for floating-point
instructions (fadd/fsub/fmul/fneg/fcmp/select/fabs/floor), divisions and square roots.
The controller sample (ESMOBC + ESMO with 10 Euler substeps) calls libm and other compiled
functions, so its counts are a hand count of the source (CONTROL_COUNTS, approximate).

Unit costs are measured in the same run with numba loops over 2**16 elements (best of 30,
so that a busy machine inflates them less): throughput
per element, vectorised (what the batch layout gets) and, in a subprocess with numba's
loop and SLP vectorisers off, scalar (what one run gets). libm ``tanh`` and ``sin`` are
calls and never vectorise. The floor is counts x unit costs: the time the arithmetic needs
if nothing else (latency chains, loads, branches, calls) cost anything.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import time

import numba
import numpy as np

# Hand count of one ESMOBC controller sample with the ESMO's 10 Euler substeps, from
# control/esmobc.py, observers/esmo.py and model.py (f1: 2 tanh + 1 division; f2: 3
# divisions; g2: 3 divisions), plus reference (sin, cos), encoder, driver and health check.
CONTROL_COUNTS = {"flop": 510, "div": 62, "sqrt": 0, "tanh_libm": 33, "trig": 2}

N = 2**16


@numba.njit(error_model="numpy")
def _flop(a, b, out):
    # 16 independent multiply/add pairs and 7 adds per element: compute-bound, not loads.
    for i in range(a.size):
        x = a[i]
        y = b[i]
        t1 = x * 1.1 + y
        t2 = x * 1.2 - y
        t3 = y * 1.3 + x
        t4 = y * 1.4 - x
        t5 = x * 0.9 + 0.5
        t6 = y * 0.8 - 0.5
        t7 = x * 0.7 + 0.25
        t8 = y * 0.6 - 0.25
        out[i] = ((t1 + t2) + (t3 + t4)) + ((t5 + t6) + (t7 + t8))
    return 23  # flops per element


@numba.njit(error_model="numpy")
def _div(a, b, out):
    for i in range(a.size):
        out[i] = a[i] / b[i]
    return 1


@numba.njit(error_model="numpy")
def _sqrt(a, b, out):
    for i in range(a.size):
        out[i] = math.sqrt(b[i])
    return 1


@numba.njit(error_model="numpy")
def _tanh_libm(a, b, out):
    for i in range(a.size):
        out[i] = math.tanh(a[i])
    return 1


@numba.njit(error_model="numpy")
def _sin(a, b, out):
    for i in range(a.size):
        out[i] = math.sin(a[i])
    return 1


KERNELS = {"flop": _flop, "div": _div, "sqrt": _sqrt, "tanh_libm": _tanh_libm, "trig": _sin}


def unit_costs(repeats: int = 30) -> dict[str, float]:
    """Seconds per operation for each kind (best of ``repeats`` over 2**16 elements)."""
    rng = np.random.default_rng(0)
    a = rng.uniform(-1.0, 1.0, N)  # tanh and sin arguments of the size the loop sees
    b = rng.uniform(1.0, 3.0, N)
    out = np.empty(N)
    costs = {}
    for name, kernel in KERNELS.items():
        ops = kernel(a[:16], b[:16], out[:16])
        best = math.inf
        for _ in range(repeats):
            t = time.perf_counter()
            kernel(a, b, out)
            best = min(best, time.perf_counter() - t)
        costs[name] = best / (N * ops)
    return costs


def scalar_unit_costs() -> dict[str, float]:
    """:func:`unit_costs` with numba's vectorisers off, in a subprocess (fresh compile)."""
    env = dict(os.environ, NUMBA_LOOP_VECTORIZE="0", NUMBA_SLP_VECTORIZE="0")
    env["NUMBA_CACHE_DIR"] = os.path.join(env.get("TMPDIR", "/tmp"), "ehakit-floor-scalar")
    code = "import json, floor; print(json.dumps(floor.unit_costs()))"
    here = os.path.dirname(os.path.abspath(__file__))
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=here, env=env, capture_output=True, text=True,
        check=True,
    )  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def _ir_counts(ir: str, name: str) -> dict[str, int]:
    """Floating-point instruction counts in the IR function whose name contains ``name``."""
    start = None
    lines = ir.splitlines()
    for i, line in enumerate(lines):
        if line.startswith("define") and name in line and "cpython" not in line:
            start = i
            break
    if start is None:
        raise RuntimeError(f"no IR function named like {name!r}")
    body = []
    for line in lines[start + 1 :]:
        if line.startswith("}"):
            break
        body.append(line)
    text = "\n".join(body)

    def n(pattern: str) -> int:
        return len(re.findall(pattern, text))

    flop = n(r"= (?:fadd|fsub|fmul|fneg|fcmp) ") + n(r"= select [^,]*double") + n(r"@llvm\.fabs")
    flop += n(r"@llvm\.floor") + n(r"@llvm\.(?:minnum|maxnum|minimum|maximum)")
    return {
        "flop": flop,
        "div": n(r"= fdiv "),
        "sqrt": n(r"@llvm\.sqrt") + n(r"call [^@]*@sqrt\("),
        "tanh_libm": n(r"@tanh\("),
        "trig": 0,
    }


def plant_counts() -> dict[str, int]:
    """Counts of one right-hand side (ideal motor) and of one RK4 substep (4 of them plus
    the 65 flops that combine the stages)."""
    from ehakit.plant import rhs

    # Not cached: numba cannot show the IR of a function loaded from its cache.
    @numba.njit(error_model="numpy")
    def rhs_ideal_motor(theta, omega, p1, p2, n, u, p):
        return rhs(theta, omega, p1, p2, n, u, p, 0, 1, False)

    from ehakit.params import load_rig
    from ehakit.plant import pack_plant

    p = pack_plant(load_rig().plant)
    rhs_ideal_motor(0.5, 0.01, 3e5, 2e5, 0.0, 0.0, p)
    ir = rhs_ideal_motor.inspect_llvm(rhs_ideal_motor.signatures[0])
    one = _ir_counts(ir, "rhs_ideal_motor")
    step = {k: 4 * v for k, v in one.items()}
    step["flop"] += 65
    return {"rhs": one, "rk4": step}


def floor(n_samples: int, substeps: int, costs: dict[str, float]) -> dict:
    """Floor [s] of a run of ``n_samples`` controller samples at ``substeps`` RK4 steps."""
    counts = plant_counts()
    rk4 = sum(counts["rk4"][k] * costs[k] for k in counts["rk4"])
    ctrl = sum(CONTROL_COUNTS[k] * costs[k] for k in CONTROL_COUNTS)
    per_sample = substeps * rk4 + ctrl
    return {
        "per_run_s": n_samples * per_sample,
        "per_sample_s": per_sample,
        "rk4_substep_s": rk4,
        "control_step_s": ctrl,
        "counts_rhs": counts["rhs"],
        "counts_rk4_substep": counts["rk4"],
        "counts_control_step": CONTROL_COUNTS,
    }


if __name__ == "__main__":
    print(json.dumps(unit_costs()))
