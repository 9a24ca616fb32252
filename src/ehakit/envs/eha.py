"""``ehakit/EHA-v0``: the EHA rig as a Gymnasium environment (one episode = one scenario).

Observation (float64 vector, physical units; what a rig's controller sees):

==== ================= ======= ==========================================================
 i    name              unit    meaning
==== ================= ======= ==========================================================
 0    error             rad     measured angle minus reference, y - r
 1    angle             rad     encoder reading y (quantised, noisy as the rig's sensor)
 2    ref               rad     reference angle r
 3    ref_rate          rad/s   reference rate
 4    ref_accel         rad/s²  reference acceleration
 5    last_action       -       the previous action (0 after a reset)
 6-8  est_*             ...     with ``observe_estimates=True``: the ESMO's velocity
                                [rad/s], pressure term Da·PL/Ja [rad/s²] and lumped
                                disturbance [rad/s³], fed with y and the commanded u
==== ================= ======= ==========================================================

Action: the pump-speed command divided by the rig's pump limit, in [-1, 1] (values
outside are clipped; NaN is refused). Step k holds that command through the sensor's
delay line, the driver (deadband, saturation) and the motor over one sample period
(``rig.timing.sample_time``), exactly as :func:`ehakit.simulate` does.

Reward of step k: ``-(|e1(t_k+1)| in degrees + du_weight * |a_k - a_k-1|)``, with e1 the
*true* angle error theta - r (the one the paper's indexes measure). So an episode's return
is ``-(sum of |e1| [deg] + du_weight * total variation of the action)``: the mean error
mu_e and the command's total variation TV(u) of the indexes, over the whole episode. With
the default ``du_weight = 10``, a command change of 1 % of the pump limit per sample costs
as much as 0.1° of error; on the default rig's fast-light the paper-gain ESMOBC pays ~1.4
per sample in that term (mean error 0.43°), the PID 0.005 (mean error 6°).

The episode is truncated after the scenario's samples. If the plant breaks (a chamber
collapses, a pressure leaves the physical range, a state turns non-finite) the episode
terminates; the last reward then also charges ``divergence_error_deg`` for every sample
left, so breaking the plant never pays better than tracking with that error.

``reset(seed=...)`` seeds everything: with ``randomize`` the plant is drawn uniformly
within :func:`ehakit.envs.episode.study_ranges` (the Monte Carlo ranges of
docs/studies.md) or a mapping you pass; ``options={"noise_seed": s}`` fixes the encoder
noise stream to the one ``simulate(..., seed=s)`` uses, else it is drawn from the reset
seed. ``info`` holds ``e1`` [rad] (true error at the observation's time), ``u`` and
``u_drive`` [rad/s] (command and driver output of the step), the drawn ``params``, and at
the episode's end ``metrics``: :func:`ehakit.metrics.all_indexes` over the scenario's
evaluation window, as ``RunResult.metrics()`` computes them.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from ehakit.envs.core import (
    EST_NAMES,
    N_OBS_BASE,
    N_SCALARS,
    OBS_NAMES,
    S_A_PREV,
    S_E1,
    S_K,
    S_Y,
    single_obs,
    single_step,
)
from ehakit.envs.episode import Episode, build, draw, load_inputs, resolve_ranges
from ehakit.metrics import all_indexes
from ehakit.model import pack_model
from ehakit.observers.esmo import ESMO
from ehakit.params.rig import ModelParams
from ehakit.params.spec import ParameterError
from ehakit.plant import HEALTH_MESSAGES
from ehakit.sim.kernel import COUNTS, measure

ANGLE_BOUND = 8 * math.pi  # [rad]


def observation_space(observe_estimates: bool, scenario) -> gym.spaces.Box:
    """Bounds: angles within ±8π rad (far beyond any actuator's range), the reference's
    rate and acceleration within their peaks, the previous action in [-1, 1], the ESMO's
    estimates unbounded."""
    n = N_OBS_BASE + (len(EST_NAMES) if observe_estimates else 0)
    amp, w = scenario.reference.pack()[:2]
    high = np.full(n, np.inf)
    high[:3] = ANGLE_BOUND
    high[3] = 1.01 * amp * w + 1e-12
    high[4] = 1.01 * amp * w * w + 1e-12
    high[5] = 1.0
    return gym.spaces.Box(-high, high, dtype=np.float64)


def check_settings(du_weight: float, divergence_error_deg: float) -> None:
    """Refuse negative or non-finite reward weights, naming the field."""
    for name, value in (("du_weight", du_weight), ("divergence_error_deg", divergence_error_deg)):
        if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
            raise ParameterError(f"env.{name} = {value!r}; allowed: a finite number >= 0")


class EHAEnv(gym.Env):
    """The default rig (or any rig) tracking one scenario; see the module docstring.

    Parameters
    ----------
    scenario : str or Scenario
        Shipped scenario name or object (``slow-light``, ``slow-heavy``, ``fast-light``).
    rig : str or Rig
        Preset name, rig TOML path or object.
    observe_estimates : bool
        Append the ESMO's estimates (``observer``, ``model``) to the observation.
    randomize : bool or mapping
        Draw the plant at each reset: True for the Monte Carlo ranges of docs/studies.md,
        or ``{"plant.Af": (10, 14), "scenario.load_mass": (1, 5)}`` (uniform, absolute).
    du_weight : float
        Reward penalty per unit of action change [deg-equivalent per unit].
    divergence_error_deg : float
        Error charged for each sample left when the plant breaks [deg].
    """

    metadata = {"render_modes": []}  # noqa: RUF012 (gymnasium's convention)

    def __init__(
        self,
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
        check_settings(du_weight, divergence_error_deg)
        self.scenario, self.rig = load_inputs(scenario, rig)
        self.ranges = resolve_ranges(randomize, self.rig, self.scenario)
        self.observe_estimates = bool(observe_estimates)
        self.du_weight = float(du_weight)
        self.divergence_error_deg = float(divergence_error_deg)
        self.observer = observer or ESMO()
        self._o = self.observer.pack()
        self._m = pack_model(model or ModelParams())
        self.ts = float(self.rig.timing.sample_time)
        self.substeps = int(self.rig.timing.substeps)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        self.observation_space = observation_space(self.observe_estimates, self.scenario)
        self.observation_names = OBS_NAMES + (EST_NAMES if self.observe_estimates else ())
        self._episode: Episode | None = None
        self._out = np.zeros(4)

    @property
    def episode(self) -> Episode:
        """The current episode's packed arrays (after :meth:`reset`)."""
        if self._episode is None:
            raise RuntimeError("call reset() before step()")
        return self._episode

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        noise_seed = options.pop("noise_seed", None)
        if options:
            raise ParameterError(f"reset options: unknown {sorted(options)}; allowed: noise_seed")
        params = draw(self.ranges, self.np_random)
        if noise_seed is None:
            noise_seed = int(self.np_random.integers(2**31))
        ep = build(self.scenario, self.rig, params, int(noise_seed))
        self._episode = ep
        self._x = ep.x0.copy()
        self._pending = np.zeros(max(int(ep.sensor[1]), 1))
        y0 = float(measure(ep.x0[0], ep.noise[0], ep.sensor[COUNTS]))
        self._xh = self.observer.initial_estimate(y0)
        self._s = np.zeros(N_SCALARS)
        self._s[S_K], self._s[S_Y], self._s[S_A_PREV] = 0.0, y0, 0.0
        self._s[S_E1] = ep.x0[0] - float(self.scenario.reference(0.0)[0])
        self._done = False
        self._e1 = np.empty(ep.n_steps + 1)
        self._u = np.empty(ep.n_steps)
        self._ud = np.empty(ep.n_steps)
        self._e1[0] = self._s[S_E1]
        self._obs = np.zeros(self.observation_space.shape[0])
        single_obs(self._s, self._xh, ep.reference, self.ts, self._obs)
        return self._obs.copy(), {"e1": float(self._s[S_E1]), "params": dict(params)}

    def step(self, action):
        ep = self.episode
        if self._done:
            raise RuntimeError("the episode has ended; call reset()")
        a = float(np.asarray(action, dtype=np.float64).reshape(-1)[0])
        if math.isnan(a):
            raise ValueError("action is NaN; expected a value in [-1, 1]")
        a = min(max(a, -1.0), 1.0)
        k = int(self._s[S_K])
        code = single_step(
            self._x, ep.plant, ep.sensor, ep.reference, ep.noise, self._pending, self._o,
            self._m, self._xh, self._s, a, ep.u_scale, self.ts, self.substeps, self._obs,
            self._out,
        )  # fmt: skip
        u, u_drive, e1, da = self._out
        self._u[k], self._ud[k] = u, u_drive
        info = {"e1": float(e1), "u": float(u), "u_drive": float(u_drive)}
        reward = -(math.degrees(abs(e1)) + self.du_weight * da)
        terminated = truncated = False
        if code != 0:
            terminated = True
            left = ep.n_steps - k
            reward -= self.divergence_error_deg * left
            info["diverged"] = HEALTH_MESSAGES[code]
            info["diverge_time"] = (k + 1) * self.ts
        else:
            self._e1[k + 1] = e1
            if k + 1 == ep.n_steps:
                truncated = True
                w = slice(ep.eval_start, ep.n_steps)
                values = all_indexes(self._e1[w], self._u[w], self._ud[w], ep.u_scale)
                info["metrics"] = {key: float(v) for key, v in values.items()}
        self._done = terminated or truncated
        return self._obs.copy(), float(reward), terminated, truncated, info
