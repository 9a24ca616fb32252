"""The sampled closed loop as an explicit one-sample map ``z[k+1] = F(z[k], k)``.

:func:`ehakit.sim.kernel.closed_loop` runs the loop but keeps its state (controller memory,
ESMO estimate, delay line) inside the compiled function. The linear analysis needs that
state in the open, so :func:`advance` runs the kernel's sample with every piece of state
passed in and returned. It calls the very same compiled parts (``measure``,
``control_sample`` with the controller's own step, ``driver_output``, ``hold``), and a
test checks that it reproduces :func:`ehakit.simulate` sample for sample.

Differences from the kernel, all deliberate and only for analysis:

* no sensor noise; the encoder quantisation can be switched off (``ideal_sensor``), since a
  staircase has no derivative;
* the computation delay is a FIFO ``queue`` (oldest command first) instead of the kernel's
  ring buffer; both apply the command computed ``delay_samples`` samples earlier.

Coordinates of ``z`` (see :attr:`LoopMap.names`): the plant's ``theta, omega, P1, P2``
(plus the pump speed ``n`` when the motor has a lag), the controller's dynamic memory (as
its class declares in ``linear_states``; ESMOBC: the DSC filter states ``a1f, a2f``; PID:
integral, derivative filter, last error), the observer's estimate (ESMO: ``xh1, xh2,
xh3, xhe``) and the delay line.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from numba import types

from ehakit._jit import njit
from ehakit.control.base import Controller
from ehakit.control.sample import control_sample
from ehakit.params.rig import Rig
from ehakit.plant import N_STATE, PUMP, THETA, driver_output, hold, plant_health
from ehakit.reference import reference_at
from ehakit.scenario import Scenario
from ehakit.sim.kernel import FUNCS, VECTOR, estimate_finite, measure
from ehakit.sim.run import prepare

PLANT_NAMES = ("theta", "omega", "P1", "P2", "n")
F8, I64 = types.float64, types.int64
ADVANCE_SIGNATURE = types.Tuple((I64, F8))(
    *FUNCS, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, F8, VECTOR, VECTOR, VECTOR, VECTOR, I64,
    I64, F8, I64, types.boolean,
)  # fmt: skip
CONTROLLER_ADVANCE_SIGNATURE = F8(
    *FUNCS, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, VECTOR, F8, I64, F8
)


@njit(signature=ADVANCE_SIGNATURE)
def advance(
    step, correct, predict, p, c, m, o, ref, counts, x, cs, xh, queue, k0, n, ts, substeps,
    ideal_motor,
):  # fmt: skip
    """Run samples ``k0 .. k0+n-1`` of the loop in place; return ``(status, u_last)``.

    The body is :func:`ehakit.sim.kernel.closed_loop`'s, without noise and logging:
    measure -> control_sample -> delay line -> driver -> hold -> ``substeps`` RK4 steps.
    ``status`` is 0, or the kernel's health code at the first broken sample.
    """
    h = ts / substeps
    d = queue.shape[0]
    u = 0.0
    truth = np.empty(N_STATE)
    for k in range(k0, k0 + n):
        t = k * ts
        r, rd, rdd = reference_at(ref, t)
        y = measure(x[THETA], 0.0, counts)
        for i in range(N_STATE):
            truth[i] = x[i]
        u, _v = control_sample(step, correct, predict, c, m, o, cs, xh, truth, y, r, rd, rdd, ts)
        if d > 0:
            u_applied = queue[0]
            for i in range(d - 1):
                queue[i] = queue[i + 1]
            queue[d - 1] = u
        else:
            u_applied = u
        u_drive = driver_output(u_applied, p)
        if ideal_motor:
            x[PUMP] = u_drive
        hold(x, u_drive, p, h, substeps)
        status = plant_health(x, p)
        if status == 0 and not estimate_finite(u, xh):
            status = 4
        if status != 0:
            return status, u
    return 0, u


@njit
def plant_advance(p, x, u_applied, ts, substeps, ideal_motor):
    """The plant's part of one sample: driver, hold, ``substeps`` RK4 steps (in place)."""
    u_drive = driver_output(u_applied, p)
    if ideal_motor:
        x[PUMP] = u_drive
    hold(x, u_drive, p, ts / substeps, substeps)


@njit(signature=CONTROLLER_ADVANCE_SIGNATURE)
def controller_advance(step, correct, predict, c, m, o, ref, cs, xh, queue, truth, y, k, ts):
    """The controller's part of sample ``k`` for measured angle ``y`` [rad] (in place).

    ``truth`` is the plant state the controller may see. Returns the command that reaches
    the driver this sample (the delay line's oldest entry if there is a delay, else the
    fresh command) [rad/s].
    """
    r, rd, rdd = reference_at(ref, k * ts)
    u, _v = control_sample(step, correct, predict, c, m, o, cs, xh, truth, y, r, rd, rdd, ts)
    d = queue.shape[0]
    if d == 0:
        return u
    u_applied = queue[0]
    for i in range(d - 1):
        queue[i] = queue[i + 1]
    queue[d - 1] = u
    return u_applied


@dataclass
class LoopState:
    """Everything that evolves from sample to sample, plus the sample index ``k``."""

    x: np.ndarray  # plant [theta, omega, P1, P2, n] [rad, rad/s, Pa, Pa, rad/s]
    cs: np.ndarray  # controller memory (layout per controller class)
    xh: np.ndarray  # observer estimate (ESMO: [rad, rad/s, rad/s², rad/s³])
    queue: np.ndarray  # delayed commands, oldest first [rad/s]
    k: int

    def copy(self) -> LoopState:
        """Deep copy."""
        return LoopState(self.x.copy(), self.cs.copy(), self.xh.copy(), self.queue.copy(), self.k)


@dataclass(frozen=True)
class LoopMap:
    """One controller + rig + reference as the map ``z[k+1] = F(z[k], k)``.

    Build with :meth:`from_parts`. ``sample_time`` [s] is the controller period and
    ``substeps`` the plant's RK4 steps per sample; the ESMO keeps its own ``substeps``.
    """

    plant: np.ndarray
    controller: np.ndarray
    model: np.ndarray
    observer: np.ndarray
    reference: np.ndarray
    counts: float
    delay: int
    sample_time: float
    substeps: int
    ideal_motor: bool
    x0: np.ndarray
    parts: tuple = ()
    settings: Controller | None = None
    controller_class: type[Controller] = Controller
    observer_names: tuple[str, ...] = ()
    memory0: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))
    estimate0: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0))

    @classmethod
    def from_parts(
        cls,
        controller: Controller,
        scenario: Scenario,
        rig: Rig,
        *,
        ideal_sensor: bool = True,
        sample_time: float | None = None,
    ) -> LoopMap:
        """Pack a loop exactly as :func:`ehakit.simulate` does (same ``prepare``).

        ``sample_time`` [s] overrides the rig's; the plant step ``Ts/substeps`` is then kept
        (``substeps`` rescaled, at least 1). ``ideal_sensor`` drops the encoder quantisation.
        """
        if sample_time is not None:
            base = rig.timing.sample_time / rig.timing.substeps
            steps = max(1, round(sample_time / base))
            rig = rig.with_overrides({"timing.sample_time": sample_time, "timing.substeps": steps})
        if ideal_sensor:
            rig = rig.with_overrides({"sensor.counts_per_rev": 0, "sensor.noise_std": 0.0})
        inputs = prepare(controller, scenario, rig)
        y0 = float(measure(inputs.x0[THETA], 0.0, float(inputs.sensor[0])))
        state = controller.init(y0)
        return cls(
            parts=inputs.parts,
            settings=controller,
            controller_class=type(controller),
            observer_names=_estimate_names(controller),
            memory0=state.memory,
            estimate0=state.estimate,
            plant=inputs.plant,
            controller=inputs.controller,
            model=inputs.model,
            observer=inputs.observer,
            reference=inputs.reference,
            counts=float(inputs.sensor[0]),
            delay=int(inputs.sensor[1]),
            sample_time=inputs.sample_time,
            substeps=inputs.substeps,
            ideal_motor=bool(inputs.plant[_taum_index()] <= 0.0),
            x0=inputs.x0,
        )

    def with_observer(self, **changes: float) -> LoopMap:
        """Copy with packed ESMO entries replaced, e.g. ``eta=3.0`` (see observers.esmo)."""
        from ehakit.observers import esmo

        o = self.observer.copy()
        for key, value in changes.items():
            o[getattr(esmo, key.upper())] = value
        return dataclasses.replace(self, observer=o)

    # ----- state handling -------------------------------------------------------------
    def initial_state(self) -> LoopState:
        """The state a run starts from, as in the kernel: plant at rest, the controller's
        ``init`` at the first (noise-free) measurement."""
        return LoopState(
            self.x0.copy(), self.memory0.copy(), self.estimate0.copy(), np.zeros(self.delay), 0
        )

    def run(self, state: LoopState, n: int) -> LoopState:
        """Return the state ``n`` samples after ``state`` (raise if the loop breaks)."""
        s = state.copy()
        status, _ = advance(
            *self.parts,
            self.plant,
            self.controller,
            self.model,
            self.observer,
            self.reference,
            self.counts,
            s.x,
            s.cs,
            s.xh,
            s.queue,
            s.k,
            n,
            self.sample_time,
            self.substeps,
            self.ideal_motor,
        )
        if status != 0:
            from ehakit.plant import HEALTH_MESSAGES
            from ehakit.sim.run import SimulationError

            raise SimulationError(HEALTH_MESSAGES[status], (s.k + n) * self.sample_time, s.x)
        s.k += n
        return s

    def state_at(self, time: float) -> LoopState:
        """Run from the start to the sample nearest ``time`` [s]."""
        return self.run(self.initial_state(), round(time / self.sample_time))

    @property
    def plant_slots(self) -> tuple[int, ...]:
        """Indices of the plant state that are states (the pump speed only with a lag)."""
        return (0, 1, 2, 3) if self.ideal_motor else (0, 1, 2, 3, 4)

    @property
    def memory_slots(self) -> tuple[int, ...]:
        """Indices of the controller memory that are dynamic states."""
        return tuple(i for i, _, _ in self.controller_class.linear_states)

    @property
    def n_estimate(self) -> int:
        """Slots of the observer's estimate."""
        return len(self.estimate0)

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the coordinates of ``z``: plant, controller memory, observer, delay line."""
        plant = tuple(PLANT_NAMES[i] for i in self.plant_slots)
        memory = tuple(name for _, name, _ in self.controller_class.linear_states)
        queue = tuple(f"u_delay{i + 1}" for i in range(self.delay))
        return plant + memory + self.observer_names + queue

    @property
    def n_plant(self) -> int:
        """Number of plant coordinates at the start of ``z``."""
        return len(self.plant_slots)

    def pack(self, s: LoopState) -> np.ndarray:
        """The coordinates ``z`` of a state."""
        return np.concatenate(
            [s.x[list(self.plant_slots)], s.cs[list(self.memory_slots)], s.xh, s.queue]
        )

    def unpack(self, z: np.ndarray, template: LoopState) -> LoopState:
        """A state with coordinates ``z``; flags, k and the held pump speed from ``template``."""
        s = template.copy()
        i = 0
        for j in self.plant_slots:
            s.x[j] = z[i]
            i += 1
        for j in self.memory_slots:
            s.cs[j] = z[i]
            i += 1
        ne = self.n_estimate
        s.xh[:] = z[i : i + ne]
        i += ne
        s.queue[:] = z[i : i + self.delay]
        for slot in self.controller_class.flag_slots:
            s.cs[slot] = 1.0
        return s

    def step(self, z: np.ndarray, template: LoopState) -> np.ndarray:
        """``F(z, k)``: coordinates one sample later, ``k = template.k``."""
        return self.pack(self.run(self.unpack(z, template), 1))

    def typical_scale(self) -> np.ndarray:
        """A magnitude per coordinate of ``z`` for finite-difference steps and scaling.

        Angles 10 mrad, speeds 10 mrad/s, pressures 1 bar, pump speed and commands 10 rad/s,
        the ESMO's x^3 1 rad/s², x^e 100 rad/s³ (another observer: 1 per slot); the
        controller memory as its class declares (``linear_states``).
        """
        plant = {0: 1e-2, 1: 1e-2, 2: 1e5, 3: 1e5, 4: 10.0}
        esmo = (1e-2, 1e-2, 1.0, 1e2)
        est = esmo if self.observer_names == ("xh1", "xh2", "xh3", "xhe") else (1.0,) * len(
            self.observer_names
        )
        return np.concatenate(
            [
                [plant[j] for j in self.plant_slots],
                [scale for _, _, scale in self.controller_class.linear_states],
                est,
                np.full(self.delay, 10.0),
            ]
        )


def _estimate_names(controller: Controller) -> tuple[str, ...]:
    obs = controller.active_observer
    names = tuple(obs.estimate_names)
    if len(names) != obs.estimate_size:
        names = tuple(f"{obs.name}{i + 1}" for i in range(obs.estimate_size))
    return names


def _taum_index() -> int:
    from ehakit.plant import TAUM

    return TAUM
