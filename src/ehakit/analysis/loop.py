"""The sampled closed loop as an explicit one-sample map ``z[k+1] = F(z[k], k)``.

:func:`ehakit.sim.kernel.closed_loop` runs the loop but keeps its state (controller memory,
ESMO estimate, delay line) inside the compiled function. The linear analysis needs that
state in the open, so :func:`advance` repeats the kernel's sample body, statement for
statement, with every piece of state passed in and returned. It calls the very same
compiled parts (``measure``, ``control_sample``, ``driver_output``, ``rk4``), and a test
checks that it reproduces :func:`ehakit.simulate` sample for sample.

Differences from the kernel, all deliberate and only for analysis:

* no sensor noise; the encoder quantisation can be switched off (``ideal_sensor``), since a
  staircase has no derivative;
* the computation delay is a FIFO ``queue`` (oldest command first) instead of the kernel's
  ring buffer; both apply the command computed ``delay_samples`` samples earlier.

Coordinates of ``z`` (see :attr:`LoopMap.names`): the plant's ``theta, omega, P1, P2``
(plus the pump speed ``n`` when the motor has a lag), the controller's dynamic memory
(ESMOBC: the DSC filter states ``a1f, a2f``; PID: integral, derivative filter, last error;
STW: the twisting integral), the ESMO estimate ``xh1, xh2, xh3, xhe`` and the delay line.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ehakit._jit import njit
from ehakit.control.base import KIND, N_CTRL_STATE, Controller
from ehakit.control.sample import control_sample
from ehakit.params.rig import Rig
from ehakit.plant import PUMP, THETA, driver_output, hold, plant_health
from ehakit.reference import reference_at
from ehakit.scenario import Scenario
from ehakit.sim.kernel import measure
from ehakit.sim.run import prepare

# Dynamic controller-memory slots and their names, per controller kind (control/*.py).
MEMORY_SLOTS = {
    0: ((0, "a1f"), (1, "a2f")),
    1: ((0, "integral"), (1, "dfilt"), (2, "eprev")),
    2: ((0, "v_stw"),),
}
# Slot holding the "started" flag, per kind (set after the first sample).
STARTED_SLOT = {0: 2, 1: 3, 2: None}
PLANT_NAMES = ("theta", "omega", "P1", "P2", "n")
OBSERVER_NAMES = ("xh1", "xh2", "xh3", "xhe")


@njit
def advance(p, c, m, o, ref, counts, x, cs, xh, queue, k0, n, ts, substeps, ideal_motor):
    """Run samples ``k0 .. k0+n-1`` of the loop in place; return ``(status, u_last)``.

    The body is :func:`ehakit.sim.kernel.closed_loop`'s, without noise and logging:
    measure -> control_sample -> delay line -> driver -> hold -> ``substeps`` RK4 steps.
    ``status`` is 0, or the kernel's health code at the first broken sample.
    """
    h = ts / substeps
    d = queue.shape[0]
    u = 0.0
    for k in range(k0, k0 + n):
        t = k * ts
        r, rd, rdd = reference_at(ref, t)
        y = measure(x[THETA], 0.0, counts)
        u, _v = control_sample(c, m, o, cs, xh, y, r, rd, rdd, ts)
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
        if status == 0 and not (math.isfinite(u) and math.isfinite(xh[1] + xh[2] + xh[3])):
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


@njit
def controller_advance(c, m, o, ref, cs, xh, queue, y, k, ts):
    """The controller's part of sample ``k`` for measured angle ``y`` [rad] (in place).

    Returns the command that reaches the driver this sample (the delay line's oldest entry
    if there is a delay, else the fresh command) [rad/s].
    """
    r, rd, rdd = reference_at(ref, k * ts)
    u, _v = control_sample(c, m, o, cs, xh, y, r, rd, rdd, ts)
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
    cs: np.ndarray  # controller memory (layout per controller, see MEMORY_SLOTS)
    xh: np.ndarray  # ESMO estimate [rad, rad/s, rad/s², rad/s³]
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
        return cls(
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

    @property
    def kind(self) -> int:
        """Controller kind code (0 ESMOBC, 1 PID/PIDVFF, 2 STW)."""
        return int(self.controller[KIND])

    # ----- state handling -------------------------------------------------------------
    def initial_state(self) -> LoopState:
        """The state a run starts from, as in the kernel: plant at rest, x^ = [y0, 0, 0, 0]."""
        x = self.x0.copy()
        y0 = measure(x[THETA], 0.0, self.counts)
        return LoopState(
            x, np.zeros(N_CTRL_STATE), np.array([y0, 0.0, 0.0, 0.0]), np.zeros(self.delay), 0
        )

    def run(self, state: LoopState, n: int) -> LoopState:
        """Return the state ``n`` samples after ``state`` (raise if the loop breaks)."""
        s = state.copy()
        status, _ = advance(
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
        return tuple(i for i, _ in MEMORY_SLOTS[self.kind])

    @property
    def names(self) -> tuple[str, ...]:
        """Names of the coordinates of ``z``: plant, controller memory, ESMO, delay line."""
        plant = tuple(PLANT_NAMES[i] for i in self.plant_slots)
        memory = tuple(name for _, name in MEMORY_SLOTS[self.kind])
        queue = tuple(f"u_delay{i + 1}" for i in range(self.delay))
        return plant + memory + OBSERVER_NAMES + queue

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
        s.xh[:] = z[i : i + 4]
        i += 4
        s.queue[:] = z[i : i + self.delay]
        started = STARTED_SLOT[self.kind]
        if started is not None:
            s.cs[started] = 1.0
        return s

    def step(self, z: np.ndarray, template: LoopState) -> np.ndarray:
        """``F(z, k)``: coordinates one sample later, ``k = template.k``."""
        return self.pack(self.run(self.unpack(z, template), 1))

    def typical_scale(self) -> np.ndarray:
        """A magnitude per coordinate of ``z`` for finite-difference steps and scaling.

        Angles 10 mrad, speeds 10 mrad/s, pressures 1 bar, pump speed and commands 10 rad/s,
        x^3 1 rad/s², x^e 100 rad/s³. PID memory in its own units (integral as a command).
        """
        plant = {0: 1e-2, 1: 1e-2, 2: 1e5, 3: 1e5, 4: 10.0}
        memory = {
            0: {0: 1e-2, 1: 1.0},
            1: {0: 10.0, 1: 1e-2, 2: 1e-2},
            2: {0: 10.0},
        }[self.kind]
        return np.concatenate(
            [
                [plant[j] for j in self.plant_slots],
                [memory[j] for j in self.memory_slots],
                [1e-2, 1e-2, 1.0, 1e2],
                np.full(self.delay, 10.0),
            ]
        )


def _taum_index() -> int:
    from ehakit.plant import TAUM

    return TAUM
