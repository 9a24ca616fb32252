"""Run an ehakit controller as a policy through the Gymnasium env, and check it against
``ehakit.simulate``.

The controller's ``init``/``update`` map each observation of ``ehakit/EHA-v0`` to an
action (its command over the pump limit); the env's end-of-episode ``metrics`` must equal
``simulate``'s indexes for the same controller, scenario and rig. The env multiplies the
action by the pump limit; where no float64 action gives the command back exactly (one
command in a few hundred with the default rig's 2000 rad/s limit) the applied command
differs in its last bit. A smooth loop forgets that: PID on fast-light agrees to 4e-15,
so the check allows 1e-9 relative. A chaotic loop amplifies it: ESMOBC, at the pump limit
40 % of the time on the default rig, drifts by 1-2 % in its indexes (reported as a
MISMATCH, exit 1). Usage::

    python examples/controller_as_policy.py [CONTROLLER] [SCENARIO] [RIG]
    # defaults: pid fast-light default-rig; exits 1 if an index differs
"""

from __future__ import annotations

import sys

import gymnasium as gym

import ehakit as ek
import ehakit.envs  # registers ehakit/EHA-v0
from ehakit.envs import ControllerPolicy

TOLERANCE = 1e-9


def run(controller: str = "pid", scenario: str = "fast-light", rig: str = "default-rig"):
    """Return (env metrics, simulate metrics, episode return) for one episode."""
    env = gym.make("ehakit/EHA-v0", scenario=scenario, rig=rig)
    policy = ControllerPolicy.for_env(ek.make_controller(controller), env)
    obs, info = env.reset(seed=0, options={"noise_seed": 0})
    policy.reset(obs)
    total, done = 0.0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        total += reward
        done = terminated or truncated
    if terminated:
        raise SystemExit(f"the episode diverged: {info['diverged']}")
    reference = ek.simulate(policy.controller, scenario, rig, seed=0).metrics()
    return info["metrics"], reference, total


def main(argv: list[str]) -> int:
    names = (argv + ["pid", "fast-light", "default-rig"][len(argv) :])[:3]
    env_m, sim_m, total = run(*names)
    print(f"{names[0]} on {names[1]} ({names[2]}): episode return {total:.6g}")
    print(f"{'index':10} {'env':>14} {'simulate':>14} {'rel. diff':>10}")
    worst = 0.0
    for key, ref in sim_m.items():
        diff = abs(env_m[key] - ref) / max(abs(ref), 1e-300)
        worst = max(worst, diff if ref != 0 else abs(env_m[key]))
        print(f"{key:10} {env_m[key]:14.8g} {ref:14.8g} {diff:10.1e}")
    ok = worst <= TOLERANCE
    print(f"largest relative difference {worst:.1e}: {'OK' if ok else 'MISMATCH'}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
