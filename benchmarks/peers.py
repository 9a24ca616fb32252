"""The same closed loop written the way a user of each peer tool would write it.

Every peer runs the loop ehakit runs (sensor -> ESMOBC + ESMO -> driver -> zero-order hold
-> truth plant, 1 kHz) and differs only in how the plant is integrated between samples:

* ``scipy_loop``: one ``scipy.integrate.solve_ivp`` call per sample (LSODA or Radau) on the
  truth plant's right-hand side;
* ``control_loop``: python-control 0.10's ``input_output_response`` on a ``NonlinearIOSystem``
  of the plant, one call per sample. python-control cannot interconnect a discrete-time
  controller with a continuous-time plant in one system, so its users step the plant over
  each sample period from Python, which is what this does;
* ``bdsim_loop``: a bdsim block diagram with a clocked controller block and the plant as a
  continuous block (bdsim integrates between clock ticks with solve_ivp).

The controller in every peer loop is ehakit's compiled ``control_sample`` called from
Python, and the plant right-hand side is ehakit's compiled ``plant_rhs``: the comparison is
of the integrators and loop machinery, with the peers given the fastest model code there
is. Each function returns ``theta`` [rad] at every sample time t_k (before the hold), as
row k of ehakit's log.
"""

from __future__ import annotations

import numpy as np

from ehakit.control.sample import update_sample
from ehakit.plant import N_STATE, PUMP, TAUM, THETA, driver_output, plant_rhs
from ehakit.reference import reference_at
from ehakit.sim.kernel import COUNTS, DELAY, measure
from ehakit.sim.run import LoopInputs

# Error scale per state for absolute tolerances: 1 rad, 1 rad/s, 1 MPa, 1 MPa, 1000 rad/s.
STATE_SCALE = np.array([1.0, 1.0, 1e6, 1e6, 1e3])


class _Controller:
    """ehakit's compiled controller sample, driven from Python (ESMOBC + ESMO, delay, driver)."""

    def __init__(self, inputs: LoopInputs):
        if int(inputs.sensor[DELAY]) != 0:
            raise ValueError("the peer loops assume no computation delay")
        self.i = inputs
        self.cs = inputs.memory.copy()
        self.xh = inputs.estimate.copy()
        self.ideal = inputs.plant[TAUM] <= 0.0

    def __call__(self, k: int, x: np.ndarray) -> float:
        """Driver command for sample ``k`` at plant state ``x`` (sets an ideal pump's speed)."""
        i = self.i
        r, rd, rdd = reference_at(i.reference, k * i.sample_time)
        y = measure(x[THETA], i.noise[k], i.sensor[COUNTS])
        u, _ = update_sample(
            *i.parts, i.controller, i.model, i.observer, self.cs, self.xh, x, y, r, rd, rdd,
            i.sample_time,
        )  # fmt: skip
        u_drive = driver_output(u, i.plant)
        if self.ideal:
            x[PUMP] = u_drive
        return u_drive


def _rhs(p):
    def f(_t, x, u):
        dx = np.empty(N_STATE)
        plant_rhs(x, u, p, dx)
        return dx

    return f


def scipy_loop(inputs: LoopInputs, method: str, rtol: float, atol_scale: float) -> np.ndarray:
    """The hand-written loop: solve_ivp over each sample period; ``theta`` [rad] per sample."""
    from scipy.integrate import solve_ivp

    ctrl = _Controller(inputs)
    f = _rhs(inputs.plant)
    atol = atol_scale * STATE_SCALE
    ts = inputs.sample_time
    x = inputs.x0.copy()
    theta = np.empty(inputs.n_steps)
    for k in range(inputs.n_steps):
        u = ctrl(k, x)
        theta[k] = x[THETA]
        t = k * ts
        sol = solve_ivp(f, (t, t + ts), x, method=method, rtol=rtol, atol=atol, args=(u,))
        if not sol.success:
            raise RuntimeError(f"solve_ivp failed at t = {t:.4f} s: {sol.message}")
        x = sol.y[:, -1].copy()
    return theta


def control_loop(inputs: LoopInputs, rtol: float, atol_scale: float, method: str) -> np.ndarray:
    """python-control: input_output_response on the plant, one sample period per call."""
    import control as ct

    ctrl = _Controller(inputs)
    p = inputs.plant

    def updfcn(_t, x, u, _params):
        dx = np.empty(N_STATE)
        plant_rhs(np.asarray(x, dtype=float), float(u[0]), p, dx)
        return dx

    plant = ct.nlsys(updfcn, None, inputs=1, states=N_STATE, outputs=N_STATE, name="eha")
    kwargs = {"rtol": rtol, "atol": atol_scale * STATE_SCALE}
    ts = inputs.sample_time
    x = inputs.x0.copy()
    theta = np.empty(inputs.n_steps)
    for k in range(inputs.n_steps):
        u = ctrl(k, x)
        theta[k] = x[THETA]
        t = k * ts
        resp = ct.input_output_response(
            plant,
            [t, t + ts],
            [u, u],
            x,
            solve_ivp_method=method,
            solve_ivp_kwargs=kwargs,
            return_states=True,
        )
        x = np.array(resp.states[:, -1], dtype=float)
    return theta


def bdsim_loop(inputs: LoopInputs, rtol: float, atol_scale: float) -> np.ndarray:
    """bdsim: a sampled controller block and the plant as a continuous block.

    bdsim integrates the continuous blocks with solve_ivp between clock ticks (LSODA here).
    An ideal pump's speed is the held command itself, so the plant block reads it from
    its input rather than from its (frozen) fifth state.
    """
    import bdsim
    from bdsim.components import ContinuousBlock, SampledBlock

    ctrl = _Controller(inputs)
    p = inputs.plant
    ts = inputs.sample_time
    n = inputs.n_steps
    theta = np.full(n, np.nan)
    ideal = ctrl.ideal

    class Plant(ContinuousBlock):
        nin = 1
        nout = 1

        def __init__(self, **blockargs):
            super().__init__(x0=inputs.x0.copy(), **blockargs)

        def output(self, t, inports, x):
            return [np.array(x, dtype=float)]

        def deriv(self, t, inports, x):
            xs = np.array(x, dtype=float)
            u = float(inports[0])
            if ideal:
                xs[PUMP] = u
            dx = np.empty(N_STATE)
            plant_rhs(xs, u, p, dx)
            return dx

    # bdsim's first clock tick is at t = Ts; the command for [0, Ts) is the block's initial
    # state, computed here from the initial plant state.
    x_start = inputs.x0.copy()
    theta[0] = x_start[THETA]
    u0 = ctrl(0, x_start)

    class Controller(SampledBlock):
        nin = 1
        nout = 1

        def __init__(self, clock, **blockargs):
            super().__init__(clock=clock, x0=[u0], **blockargs)

        def output(self, t, inports, x):
            return [float(x[0])]

        def next(self, t, inports, x):
            k = round(t / ts)
            if k == 0 or k >= n:
                return np.array([u0 if k == 0 else float(x[0])])
            xs = np.array(inports[0], dtype=float)
            theta[k] = xs[THETA]
            return np.array([ctrl(k, xs)])

    sim = bdsim.BDSim(animation=False, graphics=False, progress=False, banner=False)
    bd = sim.blockdiagram()
    clock = bd.clock(ts, "s", offset=0.0)
    plant = Plant(bd=bd)
    law = Controller(clock, bd=bd)
    bd.connect(plant, law)
    bd.connect(law, plant)
    bd.compile(report=False)
    sim.run(
        bd,
        T=(n - 0.5) * ts,
        solver="LSODA",
        solver_args={"rtol": rtol, "atol": atol_scale * STATE_SCALE},
    )
    return theta


def bdsim_available() -> bool:
    """Whether bdsim can be imported (it is optional)."""
    try:
        import bdsim  # noqa: F401
    except ImportError:
        return False
    return True
