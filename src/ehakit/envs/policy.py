"""Any ehakit controller as a policy of ``ehakit/EHA-v0`` (a baseline, or a teacher).

The controller sees what it sees in :func:`ehakit.simulate`: the measured angle and the
reference from the observation, one sample period per step; its command is divided by
the rig's pump limit to give the action. Run through the environment, a smooth loop's
indexes equal ``simulate``'s (PID: 4e-15, tested to 1e-12 relative;
``examples/controller_as_policy.py`` says when a chaotic loop drifts).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ehakit.control.base import Controller, ControllerState


class ControllerPolicy:
    """Callable ``policy(obs) -> action`` driving ``controller`` from the observation.

    Call :meth:`reset` with the first observation of each episode. ``u_scale`` [rad/s] is
    the env's action scale (its rig's pump limit); ``ts`` [s] its sample time. A
    controller without ``u_limit`` gets ``u_scale`` as its limit, as ``simulate`` does.
    """

    def __init__(self, controller: Controller, u_scale: float, ts: float):
        if math.isinf(controller.u_limit):
            controller = dataclasses.replace(controller, u_limit=float(u_scale))
        self.controller = controller
        self.u_scale = float(u_scale)
        self.ts = float(ts)
        self.state: ControllerState | None = None

    @classmethod
    def for_env(cls, controller: Controller, env) -> ControllerPolicy:
        """Policy for an :class:`~ehakit.envs.EHAEnv` (or a wrapper of one)."""
        base = env.unwrapped
        return cls(controller, base.rig.plant.pump_speed_max, base.ts)

    def reset(self, obs: np.ndarray) -> None:
        """Fresh controller state from the episode's first observation."""
        self.state = self.controller.init(float(obs[1]))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        if self.state is None:
            self.reset(obs)
        u, self.state = self.controller.update(
            self.state, float(obs[1]), (float(obs[2]), float(obs[3]), float(obs[4])), self.ts
        )
        return np.array([command_to_action(u, self.u_scale)], dtype=np.float64)


def command_to_action(u: float, u_scale: float) -> float:
    """``u / u_scale``, nudged by one ulp where that makes the env's ``a * u_scale`` give
    back ``u`` exactly (a chaotic loop would otherwise drift from ``simulate``)."""
    a = u / u_scale
    if a * u_scale != u:
        for cand in (math.nextafter(a, math.inf), math.nextafter(a, -math.inf)):
            if cand * u_scale == u:
                return cand
    return a
