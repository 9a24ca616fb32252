"""Single closed-loop runs: pack the inputs, call the compiled loop, wrap the log."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ehakit.control.base import Controller
from ehakit.model import pack_model
from ehakit.params.presets import load_rig
from ehakit.params.rig import Rig
from ehakit.plant import HEALTH_MESSAGES, initial_state, pack_plant
from ehakit.scenario import Scenario, load_scenario
from ehakit.sim.kernel import COUNTS, FULL_COLUMNS, METRIC_COLUMNS, closed_loop, measure
from ehakit.sim.preflight import check_memory, check_relief, check_run, check_start

if TYPE_CHECKING:  # the run record imports the engine's column layout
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
    theta0 = scenario.start_angle
    check_start(plant, scenario)
    check_memory(n, len(FULL_COLUMNS), rig.sensor.noise_std > 0, ts)  # before allocating
    noise = np.zeros(n)
    if rig.sensor.noise_std > 0:
        noise = np.random.default_rng(seed).normal(0.0, rig.sensor.noise_std, n)
    ctrl = resolve(controller, rig)
    sensor = np.array([rig.sensor.counts_per_rev, rig.sensor.delay_samples], dtype=float)
    x0 = initial_state(plant, theta0)
    if is_python(ctrl):
        parts, memory, estimate = (), np.zeros(0), np.zeros(0)
    else:
        from ehakit.control.registry import check_controller

        check_controller(ctrl)
        state = ctrl.init(float(measure(x0[0], noise[0], sensor[COUNTS])))
        parts, memory, estimate = ctrl.parts(), state.memory, state.estimate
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
        from ehakit.sim.python_loop import python_loop

        status, k = python_loop(inputs.python, inputs, full, log, fail)
    else:
        status, k = _compiled(inputs, start, full, log, fail)
    if status != 0:
        raise SimulationError(failure_message(status, inputs), k * inputs.sample_time, fail)
    return log


def _compiled(inputs: LoopInputs, start: int, full: bool, log, fail):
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
