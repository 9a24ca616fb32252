"""The same closed loop written the way a user of each peer tool would write it.

Every peer runs the loop ehakit runs (sensor -> ESMOBC + ESMO -> driver -> zero-order hold
-> truth plant, 1 kHz) and differs only in how the plant is integrated between samples and
how the loop is driven. Each peer is given in its best idiomatic form, and where an
obvious first attempt is much slower, that form too (docs/benchmarks.md has both):

* ``odeint_loop``: ``scipy.integrate.odeint`` (ODEPACK's LSODA, stepping in Fortran) over
  each sample period: scipy's fastest form for this loop;
* ``scipy_loop``: one ``scipy.integrate.solve_ivp`` call per sample (LSODA or Radau), the
  modern API's form (each step of its LSODA is a Python call);
* ``control_dt_loop``: python-control's all-discrete form, the usual workaround for its
  lack of mixed continuous/discrete interconnection: the plant as a discrete-time
  ``nlsys`` (``dt = Ts``) whose update runs the RK4 substeps (in NumPy on the compiled
  right-hand side, or compiled), the controller as a discrete ``nlsys``, joined by
  ``interconnect`` and simulated by one ``input_output_response`` over the whole horizon
  (or, ``flat``, the whole loop as one discrete ``nlsys``);
* ``control_loop``: python-control's continuous-time form, ``input_output_response`` on a
  continuous ``nlsys`` of the plant, one call per sample from Python (the first attempt);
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

from ehakit.control.sample import TRUTH_ON_RIG, update_sample
from ehakit.plant import (
    N_STATE,
    P1,
    P2,
    PUMP,
    PVAP,
    TAUM,
    THETA,
    driver_output,
    hold,
    plant_rhs,
)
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
        u_drive = self.command(k, x[THETA], self.cs, self.xh)
        if self.ideal:
            x[PUMP] = u_drive
        return u_drive

    def command(self, k: int, theta: float, cs: np.ndarray, xh: np.ndarray) -> float:
        """Driver command [rad/s] for sample ``k`` at angle ``theta`` [rad]; advances the
        controller memory ``cs`` and the ESMO estimate ``xh`` in place."""
        i = self.i
        r, rd, rdd = reference_at(i.reference, k * i.sample_time)
        y = measure(theta, i.noise[k], i.sensor[COUNTS])
        u, _ = update_sample(
            *i.parts, i.controller, i.model, i.observer, cs, xh, TRUTH_ON_RIG, y, r, rd, rdd,
            i.sample_time,
        )  # fmt: skip
        return driver_output(u, i.plant)


def _rhs(p):
    def f(_t, x, u):
        dx = np.empty(N_STATE)
        plant_rhs(x, u, p, dx)
        return dx

    return f


def scipy_loop(inputs: LoopInputs, method: str, rtol: float, atol_scale: float) -> np.ndarray:
    """The hand-written loop: solve_ivp over each sample period; ``theta`` [rad] per sample.

    The held command jumps at every sample, so each period is a new initial-value problem.
    (Starting each call with the step size the previous one ended on, ``first_step``, was
    tried and gains nothing: LSODA's and Radau's own first-step choice costs no more.)
    """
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


def odeint_loop(inputs: LoopInputs, rtol: float, atol_scale: float) -> np.ndarray:
    """scipy's ``odeint`` (ODEPACK LSODA) over each sample period; ``theta`` [rad] per sample.

    The same LSODA as ``solve_ivp(method="LSODA")``, but its steps run in Fortran rather
    than one Python call per step.
    """
    from scipy.integrate import odeint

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
        xs, info = odeint(
            f, x, (t, t + ts), args=(u,), tfirst=True, rtol=rtol, atol=atol, full_output=True
        )
        if info["message"] != "Integration successful.":
            raise RuntimeError(f"odeint failed at t = {t:.4f} s: {info['message']}")
        x = xs[-1].copy()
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


def control_dt_loop(inputs: LoopInputs, compiled_hold: bool, flat: bool = False) -> np.ndarray:
    """python-control, all discrete: one ``input_output_response`` over the whole horizon.

    The plant is a discrete-time ``nlsys`` (dt = Ts) whose update integrates one sample
    period with the loop's fixed RK4 substeps (the arithmetic of ehakit's
    :func:`ehakit.plant.hold`, so the trajectory matches ehakit's to rounding). With
    ``compiled_hold`` the update calls that compiled function (what a user who compiles
    their RK4 with numba gets); otherwise it runs the substeps in NumPy on the compiled
    right-hand side. The controller is a discrete ``nlsys`` whose output is the driver
    command for the sampled angle (direct feedthrough, as in ehakit's loop) and whose
    state is the controller memory and the ESMO estimate; ``interconnect`` joins the two.
    ``flat``: instead, the whole loop is one discrete ``nlsys`` whose update runs the
    controller sample and then the hold (python-control then only drives the loop over
    samples). ``theta`` [rad] per sample.
    """
    import control as ct

    ctrl = _Controller(inputs)
    p = inputs.plant
    ts = inputs.sample_time
    substeps = inputs.substeps
    h = ts / substeps
    hh, w = 0.5 * h, h / 6.0
    pv = p[PVAP]
    ideal = ctrl.ideal
    nc = ctrl.cs.size

    def f(x, u):
        dx = np.empty(N_STATE)
        plant_rhs(x, u, p, dx)
        return dx

    def advance(x, u):
        """The plant state one sample period on from ``x`` under held command ``u``."""
        x = np.array(x, dtype=float)
        if ideal:
            x[PUMP] = u  # an ideal pump runs at the commanded speed
        if compiled_hold:
            hold(x, u, p, h, substeps)
            return x
        for _ in range(substeps):
            k1 = f(x, u)
            k2 = f(x + hh * k1, u)
            k3 = f(x + hh * k2, u)
            k4 = f(x + h * k3, u)
            x = x + w * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            x[P1] = pv if x[P1] < pv else x[P1]  # the vapour-pressure floor, as in hold
            x[P2] = pv if x[P2] < pv else x[P2]
        return x

    x0 = np.concatenate((inputs.x0, ctrl.cs, ctrl.xh))
    times = np.arange(inputs.n_steps) * ts

    if flat:

        def loop_update(t, x, _u, _params):
            x = np.array(x, dtype=float)
            cs, xh = x[N_STATE : N_STATE + nc], x[N_STATE + nc :]
            u = ctrl.command(round(t / ts), float(x[THETA]), cs, xh)
            x[:N_STATE] = advance(x[:N_STATE], u)
            return x

        loop = ct.nlsys(
            loop_update, lambda _t, x, _u, _params: x[THETA], inputs=0, outputs=["theta"],
            states=N_STATE + nc + 4, dt=ts, name="loop",
        )  # fmt: skip
        resp = ct.input_output_response(loop, times, 0.0, x0)
        return np.asarray(resp.outputs, dtype=float).reshape(-1)

    # interconnect evaluates every output several times per sample while it resolves the
    # feedthrough, then the update once: one cached controller sample serves them all.
    last = {}

    def law(t, xc, theta):
        key = (t, float(theta), xc.tobytes())
        if last.get("key") != key:
            cs, xh = np.array(xc[:nc], dtype=float), np.array(xc[nc:], dtype=float)
            u = ctrl.command(round(t / ts), float(theta), cs, xh)
            last.update(key=key, u=u, state=np.concatenate((cs, xh)))
        return last["u"], last["state"]

    plant = ct.nlsys(
        lambda _t, x, u, _params: advance(x, float(u[0])),
        lambda _t, x, _u, _params: x[THETA], inputs=["u"], outputs=["theta"],
        states=N_STATE, dt=ts, name="plant",
    )  # fmt: skip
    controller = ct.nlsys(
        lambda t, xc, y, _params: law(t, np.asarray(xc), y[0])[1],
        lambda t, xc, y, _params: law(t, np.asarray(xc), y[0])[0],
        inputs=["theta"], outputs=["u"], states=nc + 4, dt=ts, name="esmobc",
    )  # fmt: skip
    loop = ct.interconnect(
        [plant, controller], connections=[["plant.u", "esmobc.u"], ["esmobc.theta", "plant.theta"]],
        inplist=[], outlist=["plant.theta"], dt=ts, name="loop",
    )  # fmt: skip
    resp = ct.input_output_response(loop, times, 0.0, x0)
    return np.asarray(resp.outputs, dtype=float).reshape(-1)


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

    # sysargs=False: bdsim would otherwise parse (and consume) the caller's sys.argv.
    sim = bdsim.BDSim(animation=False, graphics=False, progress=False, banner=False, sysargs=False)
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
