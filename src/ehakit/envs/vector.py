"""Many EHA plants in one vector environment, stepped by one compiled call.

:class:`EHAVectorEnv` is a :class:`gymnasium.vector.VectorEnv`: ``num_envs`` independent
episodes of one scenario (each with its own plant draw, noise and delay line), advanced
by :func:`ehakit.envs.core.vector_step`, the single environment's sample in a loop over
plants. Observations, action, reward and episode rules are :class:`~ehakit.envs.EHAEnv`'s;
sub-environment ``i`` with reset seed ``s`` is not the single env with seed ``s`` (each
sub-env draws from its own child of ``SeedSequence(s)``). Autoreset is Gymnasium's
default *next-step* mode: the step after an episode ends resets that sub-environment,
ignores its action and returns its first observation with reward 0.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from ehakit.envs.core import N_SCALARS, S_A_PREV, S_E1, S_K, S_Y, single_obs, vector_step
from ehakit.envs.eha import check_settings, observation_space
from ehakit.envs.episode import build, draw, load_inputs, resolve_ranges
from ehakit.model import pack_model
from ehakit.observers.esmo import ESMO
from ehakit.params.rig import ModelParams
from ehakit.params.spec import ParameterError
from ehakit.sim.kernel import COUNTS, measure


class EHAVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` copies of ``ehakit/EHA-v0`` in one compiled step (see the module doc).

    Takes :class:`~ehakit.envs.EHAEnv`'s keyword arguments plus ``num_envs``.
    ``info`` carries arrays ``e1``, ``u``, ``u_drive`` (as the single env) and
    ``diverged`` (bool per sub-env).
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}  # noqa: RUF012

    def __init__(
        self,
        num_envs: int = 8,
        scenario="fast-light",
        rig="default-rig",
        *,
        observe_estimates: bool = False,
        randomize=False,
        du_weight: float = 10.0,
        divergence_error_deg: float = 180.0,
        observer: ESMO | None = None,
        model: ModelParams | None = None,
    ):
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ParameterError(f"num_envs = {num_envs!r}; allowed: an integer >= 1")
        check_settings(du_weight, divergence_error_deg)
        self.num_envs = num_envs
        self.scenario, self.rig = load_inputs(scenario, rig)
        self.ranges = resolve_ranges(randomize, self.rig, self.scenario)
        self.du_weight = float(du_weight)
        self.divergence_error_deg = float(divergence_error_deg)
        self.observer = observer or ESMO()
        self._o = self.observer.pack()
        self._m = pack_model(model or ModelParams())
        self.ts = float(self.rig.timing.sample_time)
        self.substeps = int(self.rig.timing.substeps)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.single_observation_space = observation_space(bool(observe_estimates), self.scenario)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        # Sizes are the same for every plant draw: the scenario fixes the sample count.
        first = build(self.scenario, self.rig, {}, 0)
        n, n_obs = first.n_steps, self.single_observation_space.shape[0]
        self.n_steps = n
        self._x = np.zeros((num_envs, first.x0.shape[0]))
        self._p = np.zeros((num_envs, first.plant.shape[0]))
        self._sensor = np.tile(first.sensor, (num_envs, 1))
        self._ref = np.tile(first.reference, (num_envs, 1))
        self._noise = np.zeros((num_envs, n + 1))
        self._pending = np.zeros((num_envs, max(int(first.sensor[1]), 1)))
        self._xh = np.zeros((num_envs, 4))
        self._s = np.zeros((num_envs, N_SCALARS))
        self._u_scale = np.zeros(num_envs)
        self._obs = np.zeros((num_envs, n_obs))
        self._out = np.zeros((num_envs, 4))
        self._codes = np.zeros(num_envs, dtype=np.int64)
        self._prev_done = np.zeros(num_envs, dtype=np.bool_)
        self._rngs: list[np.random.Generator] = []

    def _reset_one(self, i: int) -> None:
        rng = self._rngs[i]
        ep = build(self.scenario, self.rig, draw(self.ranges, rng), int(rng.integers(2**31)))
        self._x[i] = ep.x0
        self._p[i] = ep.plant
        self._noise[i] = ep.noise
        self._pending[i] = 0.0
        self._u_scale[i] = ep.u_scale
        y0 = float(measure(ep.x0[0], ep.noise[0], ep.sensor[COUNTS]))
        self._xh[i] = self.observer.initial_estimate(y0)
        s = self._s[i]
        s[S_K], s[S_Y], s[S_A_PREV] = 0.0, y0, 0.0
        s[S_E1] = ep.x0[0] - float(self.scenario.reference(0.0)[0])
        single_obs(s, self._xh[i], self._ref[i], self.ts, self._obs[i])

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if options:
            raise ParameterError(f"reset options: unknown {sorted(options)}; allowed: none")
        root = np.random.SeedSequence(int(self.np_random.integers(2**63)))
        self._rngs = [np.random.default_rng(c) for c in root.spawn(self.num_envs)]
        for i in range(self.num_envs):
            self._reset_one(i)
        self._prev_done[:] = False
        return self._obs.copy(), {"e1": self._s[:, S_E1].copy()}

    def step(self, actions):
        if not self._rngs:
            raise RuntimeError("call reset() before step()")
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)[:, 0]
        if np.isnan(a).any():
            raise ValueError(f"actions contain NaN (sub-envs {np.flatnonzero(np.isnan(a))})")
        a = np.clip(a, -1.0, 1.0)
        active = ~self._prev_done
        k_before = self._s[:, S_K].copy()
        self._codes[:] = 0
        vector_step(
            active, self._x, self._p, self._sensor, self._ref, self._noise, self._pending,
            self._o, self._m, self._xh, self._s, a, self._u_scale, self.ts, self.substeps,
            self._obs, self._out, self._codes,
        )  # fmt: skip
        e1, da = self._out[:, 2], self._out[:, 3]
        reward = -(np.degrees(np.abs(e1)) + self.du_weight * da)
        terminated = (self._codes != 0) & active
        left = self.n_steps - k_before
        reward = np.where(terminated, reward - self.divergence_error_deg * left, reward)
        truncated = active & ~terminated & (self._s[:, S_K] >= self.n_steps)
        for i in np.flatnonzero(self._prev_done):
            self._reset_one(i)
        reward[self._prev_done] = 0.0
        info = {
            "e1": np.where(self._prev_done, self._s[:, S_E1], e1),
            "u": np.where(active, self._out[:, 0], 0.0),
            "u_drive": np.where(active, self._out[:, 1], 0.0),
            "diverged": terminated.copy(),
        }
        self._prev_done = terminated | truncated
        return self._obs.copy(), reward, terminated, truncated, info
