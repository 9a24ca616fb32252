"""Single closed-loop runs: pack the inputs, call the compiled loop, wrap the log."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ehakit.control.base import Controller
from ehakit.control.interface import PluginError, is_builtin
from ehakit.model import pack_model
from ehakit.params.presets import load_rig
from ehakit.params.rig import Rig
from ehakit.params.spec import ParameterError
from ehakit.plant import HEALTH_MESSAGES, initial_state, pack_plant
from ehakit.scenario import Scenario, load_scenario
from ehakit.sim.kernel import COUNTS, FULL_COLUMNS, METRIC_COLUMNS, closed_loop, measure
from ehakit.sim.preflight import check_memory, check_relief, check_run, check_start

if TYPE_CHECKING:  # the run record imports the engine's column layout
    from ehakit.control.guard import Parts
    from ehakit.result import RunResult


class SimulationError(RuntimeError):
    """A run diverged. ``time`` [s] and ``state`` [theta, omega, P1, P2, n] say where."""

    def __init__(self, reason: str, time: float, state: np.ndarray):
        self.reason = reason
        self.time = time
        self.state = np.asarray(state, dtype=float)
        names = ("theta", "omega", "P1", "P2", "pump_speed")
        shown = ", ".join(f"{n}={v:.6g}" for n, v in zip(names, self.state, strict=True))
        super().__init__(f"simulation diverged at t = {time:.4f} s: {reason} ({shown})")


@dataclass(frozen=True)
class LoopInputs:
    """Everything the compiled loop reads for one run: the controller's compiled parts
    ``(step, correct, predict)`` and packed arrays."""

    parts: tuple
    plant: np.ndarray
    controller: np.ndarray
    memory: np.ndarray
    estimate: np.ndarray
    model: np.ndarray
    observer: np.ndarray
    sensor: np.ndarray
    reference: np.ndarray
    x0: np.ndarray
    noise: np.ndarray
    n_steps: int
    sample_time: float
    substeps: int
    eval_start: int
    u_limit: float
    name: str = ""
    python: Controller | None = None  # a plain-Python controller runs its own loop
    guard: Parts | None = None  # a plug-in's parts, to say what it did if the loop raises


def resolve(controller: Controller, rig: Rig) -> Controller:
    """Give the controller the rig's pump limit if it declares none (u_limit = inf)."""
    if math.isinf(controller.u_limit):
        return dataclasses.replace(controller, u_limit=rig.plant.pump_speed_max)
    return controller


def prepare(
    controller: Controller, scenario: Scenario, rig: Rig, seed: int | None = 0
) -> LoopInputs:
    """Pack a run. The scenario's load replaces the rig's; noise comes from ``seed`` only."""
    plant = dataclasses.replace(rig.plant, mass=scenario.load_mass)
    ts = rig.timing.sample_time
    n = scenario.n_steps(ts)
    if n < 2:
        raise ValueError(f"scenario.duration gives {n} samples at Ts = {ts:g} s; need >= 2")
    n_eval = n - scenario.eval_start(ts)
    if n_eval < 2:
        raise ParameterError(
            f"scenario.eval_window = {scenario.eval_window:g} s holds {n_eval} samples at "
            f"timing.sample_time = {ts:g} s; the indexes need at least 2 (eval_window >= "
            f"{2 * ts:g} s)"
        )
    theta0 = scenario.start_angle
    check_start(plant, scenario)
    check_memory(n, len(FULL_COLUMNS), rig.sensor.noise_std > 0, ts)  # before allocating
    noise = np.zeros(n)
    if rig.sensor.noise_std > 0:
        noise = np.random.default_rng(seed).normal(0.0, rig.sensor.noise_std, n)
    ctrl = resolve(controller, rig)
    sensor = np.array([rig.sensor.counts_per_rev, rig.sensor.delay_samples], dtype=float)
    x0 = initial_state(plant, theta0)
    guard = None
    if is_python(ctrl):
        parts, memory, estimate = (), np.zeros(0), np.zeros(0)
    else:
        from ehakit.control.registry import check_controller

        check_controller(ctrl)
        state = ctrl.init(float(measure(x0[0], noise[0], sensor[COUNTS])))
        parts, memory, estimate = ctrl.parts(), state.memory, state.estimate
        if not (is_builtin(type(ctrl)) and is_builtin(type(ctrl.active_observer))):
            from ehakit.control.guard import Parts

            guard = Parts.of(ctrl)
    return LoopInputs(
        parts=parts,
        plant=pack_plant(plant),
        controller=ctrl.pack(),
        memory=memory,
        estimate=estimate,
        model=pack_model(ctrl.model),
        observer=ctrl.active_observer.pack(),
        sensor=sensor,
        reference=np.ascontiguousarray(scenario.reference.pack()),
        x0=x0,
        noise=noise,
        n_steps=n,
        sample_time=ts,
        substeps=int(rig.timing.substeps),
        eval_start=scenario.eval_start(ts),
        u_limit=min(ctrl.u_limit, plant.pump_speed_max),
        name=ctrl.name,
        python=ctrl if is_python(ctrl) else None,
        guard=guard,
    )


def is_python(controller: Controller) -> bool:
    """Is this a plain-Python controller (:class:`ehakit.PythonController`)."""
    return bool(getattr(controller, "python", False))


def execute(inputs: LoopInputs, full: bool = True) -> np.ndarray:
    """Run the compiled loop (for a plain-Python controller, :mod:`ehakit.sim.python_loop`);
    return the log or raise :class:`SimulationError`."""
    start = 0 if full else inputs.eval_start
    cols = len(FULL_COLUMNS) if full else len(METRIC_COLUMNS)
    log = np.zeros((inputs.n_steps - start, cols))
    fail = np.zeros_like(inputs.x0)
    if inputs.python is not None:
        from ehakit.control.guard import PartFailed, describe
        from ehakit.sim.python_loop import python_loop

        try:
            status, k = python_loop(inputs.python, inputs, full, log, fail)
        except PartFailed as failed:
            raise PluginError(describe(failed, {})) from None
    else:
        try:
            status, k = run_compiled(inputs, start, full, log, fail)
        except Exception as exc:
            if inputs.guard is None:
                raise  # ehakit's own parts: a bug of ehakit's (exit 3)
            raise PluginError(diagnose_fault(inputs, exc)) from None
    if status != 0:
        raise SimulationError(failure_message(status, inputs), k * inputs.sample_time, fail)
    return log


def run_compiled(inputs: LoopInputs, start: int, full: bool, log, fail):
    """:func:`~ehakit.sim.kernel.closed_loop` on ``inputs``; returns ``(status, k)``."""
    return closed_loop(
        *inputs.parts,
        inputs.plant,
        inputs.controller,
        inputs.model,
        inputs.observer,
        inputs.sensor,
        inputs.reference,
        inputs.x0,
        inputs.memory,
        inputs.estimate,
        inputs.n_steps,
        inputs.sample_time,
        inputs.substeps,
        inputs.noise,
        start,
        full,
        log,
        fail,
    )


#: Longest run replayed in Python to name a plug-in's fault (about 40 µs a sample).
REPLAY_LIMIT = 200_000


class _Replay:
    """The run's controller sample in Python (for :func:`ehakit.sim.python_loop.python_loop`),
    counting samples: the replay that names the slot and the time of a plug-in's fault."""

    simulator_only = True  # the loop passes the true state, as the compiled loop does

    def __init__(self, inputs: LoopInputs):
        self.inputs = inputs

    def init(self, y0: float):
        return self.inputs.memory.copy(), self.inputs.estimate.copy()

    def update(self, state, y, ref, ts, truth):
        from ehakit.control.guard import python_sample

        i, (cs, xh) = self.inputs, state
        u, _ = python_sample(i.guard, i.controller, i.model, i.observer, cs, xh, truth, y,
                             *ref, ts)  # fmt: skip
        return u, state


def diagnose_fault(inputs: LoopInputs, exc: BaseException) -> str:
    """One line saying what a plug-in's part did when the compiled loop raised ``exc``:
    the run is replayed in Python up to the failing sample (:mod:`ehakit.control.guard`),
    which names the array, the slot (or the exception) and the time."""
    from ehakit.control.guard import PartFailed, compiled_failure, describe, sizes
    from ehakit.sim.python_loop import python_loop

    if inputs.guard is None:  # only a plug-in's run is diagnosed
        return f"{type(exc).__name__}: {exc}"
    if inputs.n_steps <= REPLAY_LIMIT:
        replay = _Replay(inputs)
        log = np.zeros((inputs.n_steps - inputs.eval_start, len(METRIC_COLUMNS)))
        try:
            python_loop(replay, inputs, False, log, np.zeros_like(inputs.x0))
        except PartFailed as failed:
            shape = sizes(inputs.controller, inputs.model, inputs.memory, inputs.estimate,
                          inputs.x0)  # fmt: skip
            return describe(failed, shape)
        except Exception:  # the replay itself failed: say what the compiled loop saw
            pass
    return compiled_failure(inputs.guard, exc)


def failure_message(status: int, inputs: LoopInputs) -> str:
    """The health message, naming the controller when its output broke (code 4)."""
    if status == 4:
        return f"{HEALTH_MESSAGES[4]} (controller {inputs.name!r})"
    return HEALTH_MESSAGES[status]


def simulate(
    controller: Controller,
    scenario: Scenario | str,
    rig: Rig | str | None = None,
    seed: int | None = 0,
) -> RunResult:
    """Simulate one closed-loop run and return a :class:`~ehakit.result.RunResult`.

    Parameters
    ----------
    controller : Controller
        Any registered controller (see :func:`ehakit.make_controller`).
    scenario : Scenario or str
        A scenario or the name of a shipped one (``slow-light``, ``slow-heavy``, ``fast-light``).
    rig : Rig or str, optional
        The truth rig or a preset name / TOML path; the default rig if omitted.
    seed : int, optional
        Seed of the sensor-noise stream (used only if the rig has noise).

    Raises
    ------
    SimulationError
        If the run diverges; the message gives the time [s] and the state.
    PreflightError
        If the answer would be meaningless or the run too large
        (:mod:`ehakit.sim.preflight`).
    """
    from ehakit.result import RunResult

    scen = load_scenario(scenario) if isinstance(scenario, str) else scenario
    the_rig = load_rig() if rig is None else (load_rig(rig) if isinstance(rig, str) else rig)
    check_run(controller, scen, the_rig)  # refuses a meaningless run (RK4 bound, Nyquist)
    inputs = prepare(controller, scen, the_rig, seed)
    log = execute(inputs, full=True)
    check_relief(the_rig, scen, log)  # a relief valve opened where RK4 is unstable
    return RunResult(
        log=log,
        controller=resolve(controller, the_rig),
        scenario=scen,
        rig=the_rig,
        seed=seed,
        eval_start=inputs.eval_start,
        u_limit=inputs.u_limit,
    )
