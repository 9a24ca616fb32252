"""Steps per second of the Gymnasium environments, against baselines measured in the same run.

    python benchmarks/env_steps.py            # about 2 minutes on the 2-core machine
    python benchmarks/env_steps.py --quick    # shorter spans

Rows (fast-light on the default rig, zero action, warm compiled code; env-steps = one
plant advanced one 1 ms sample, with 10 RK4 substeps):

* ``simulate (engine)``: one :func:`ehakit.simulate` run of PID, samples per second: the
  loop with no Python in it, the ceiling for a plant sample;
* ``EHAEnv.step``: the bare environment (``ehakit.envs.EHAEnv``);
* ``gym.make(...).step``: the same through ``gym.make``'s wrappers (order enforcing,
  passive checker);
* ``SyncVectorEnv xN``: Gymnasium's vector env over N Python copies;
* ``EHAVectorEnv xN``: ehakit's vector env, all N plants in one compiled call.

Each row advances the same number of env-steps (50,000; 10,000 with ``--quick``) and
reports the best of 3 repeats (the machine is shared: single repeats vary up to 2x), in
env-steps per second and as a ratio to ``EHAEnv.step``.
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np

import ehakit as ek
import ehakit.envs  # registers ehakit/EHA-v0
from ehakit.envs import EHAEnv, EHAVectorEnv

SCENARIO = "fast-light"


REPEATS = 3


def best(measure) -> float:
    """Best rate of :data:`REPEATS` calls of ``measure() -> (env-steps, seconds)``."""
    return max(n / dt for n, dt in (measure() for _ in range(REPEATS)))


def rate_single(env, steps: int) -> float:
    action = np.zeros(1, dtype=np.float32)

    def once():
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            _, _, term, trunc, _ = env.step(action)
            if term or trunc:
                env.reset()
        return steps, time.perf_counter() - t0

    return best(once)


def rate_vector(envs, total: int) -> float:
    actions = np.zeros((envs.num_envs, 1), dtype=np.float32)
    steps = max(total // envs.num_envs, 10)

    def once():
        envs.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            envs.step(actions)
        return steps * envs.num_envs, time.perf_counter() - t0

    return best(once)


def rate_engine() -> float:
    ctrl = ek.make_controller("pid")
    ek.simulate(ctrl, SCENARIO)  # warm

    def once():
        t0 = time.perf_counter()
        run = ek.simulate(ctrl, SCENARIO)
        return len(run.log), time.perf_counter() - t0

    return best(once)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter spans")
    args = parser.parse_args()
    steps = 10_000 if args.quick else 50_000
    sizes = (1, 64, 256) if args.quick else (1, 64, 256, 1024)
    rows: list[tuple[str, float]] = []
    rate_single(EHAEnv(SCENARIO), 10)  # compile / load the cache
    rows.append(("simulate (engine)", rate_engine()))
    base = rate_single(EHAEnv(SCENARIO), steps)
    rows.append(("EHAEnv.step", base))
    rows.append(("gym.make(...).step", rate_single(gym.make("ehakit/EHA-v0"), steps)))
    sync = gym.vector.SyncVectorEnv([lambda: EHAEnv(SCENARIO)] * 64)
    rows.append(("SyncVectorEnv x64", rate_vector(sync, steps)))
    for n in sizes:
        envs = EHAVectorEnv(num_envs=n, scenario=SCENARIO)
        rows.append((f"EHAVectorEnv x{n}", rate_vector(envs, steps)))
    print(f"{'row':22} {'env-steps/s':>12} {'vs EHAEnv.step':>15}")
    for name, rate in rows:
        print(f"{name:22} {rate:12.4g} {rate / base:14.2f}x")


if __name__ == "__main__":
    main()
