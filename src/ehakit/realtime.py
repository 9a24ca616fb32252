"""Run a controller against hardware, one sample at a time, on a wall clock.

The controller code is the one the simulator runs (:meth:`Controller.update`). A rig is
anything with :class:`Hardware`'s two methods; :class:`SimulatedHardware` stands in for
the rig with ehakit's truth plant, so a real-time loop can be dry-run and compared with
:func:`ehakit.simulate` before it meets the bench.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ehakit._jit import njit
from ehakit.control.base import Controller
from ehakit.params.rig import Rig
from ehakit.params.spec import ParameterError
from ehakit.plant import PUMP, TAUM, driver_output, hold, initial_state, pack_plant
from ehakit.reference import Sine, reference_at
from ehakit.sim.kernel import measure


class Hardware(Protocol):
    """What a rig must offer the loop: an angle in, a pump-speed command out."""

    def read_angle(self) -> float:
        """Measured actuator angle [rad]."""
        ...

    def write_command(self, u: float) -> None:
        """Pump speed command [rad/s], held until the next call."""
        ...


@njit
def _advance(x, u, p, ts, substeps):
    """Hold ``u`` [rad/s] through the driver and integrate the plant ``ts`` seconds."""
    u_drive = driver_output(u, p)
    if p[TAUM] <= 0.0:
        x[PUMP] = u_drive
    hold(x, u_drive, p, ts / substeps, substeps)


class SimulatedHardware:
    """ehakit's truth plant behind the :class:`Hardware` interface (noise-free encoder).

    Each :meth:`write_command` advances the plant by one sample period with that command.
    """

    def __init__(self, rig: Rig, theta0: float, load_mass: float | None = None):
        plant = rig.plant if load_mass is None else dataclasses.replace(rig.plant, mass=load_mass)
        self._p = pack_plant(plant)
        self._counts = float(rig.sensor.counts_per_rev)
        self._ts = rig.timing.sample_time
        self._substeps = int(rig.timing.substeps)
        self.state = initial_state(plant, theta0)

    def read_angle(self) -> float:
        """Quantised encoder angle [rad]."""
        return float(measure(self.state[0], 0.0, self._counts))

    def write_command(self, u: float) -> None:
        """Apply ``u`` [rad/s] for one sample period."""
        _advance(self.state, float(u), self._p, self._ts, self._substeps)


@dataclass
class LoopLog:
    """What a real-time run recorded, one row per sample."""

    time: np.ndarray
    reference: np.ndarray
    angle: np.ndarray
    command: np.ndarray
    late: np.ndarray

    @property
    def missed_deadlines(self) -> int:
        """Samples whose computation finished after the next sample was due."""
        return int(self.late.sum())


def run_loop(
    controller: Controller,
    hardware: Hardware,
    reference: Sine,
    sample_time: float,
    n_samples: int,
    *,
    pump_speed_max: float = np.inf,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> LoopLog:
    """Run ``controller`` on ``hardware`` for ``n_samples`` periods of ``sample_time`` [s].

    ``clock``/``sleep`` default to the wall clock; pass no-op ones to run as fast as
    possible (a dry run against :class:`SimulatedHardware`). ``pump_speed_max`` [rad/s]
    fills in the controller's ``u_limit`` if it declares none.
    """
    if sample_time <= 0 or n_samples < 1:
        raise ValueError("sample_time must be > 0 s and n_samples >= 1")
    if type(controller).simulator_only:
        raise ParameterError(
            f"controller {controller.name!r} is simulator-only: it reads the true plant "
            "state, which a rig does not provide; run it with ehakit.simulate instead"
        )
    ctrl = controller
    if np.isinf(ctrl.u_limit) and np.isfinite(pump_speed_max):
        ctrl = dataclasses.replace(ctrl, u_limit=pump_speed_max)
    log = LoopLog(*(np.zeros(n_samples) for _ in range(4)), late=np.zeros(n_samples, bool))
    t_ref = reference.pack()
    state = None
    start = clock()
    for k in range(n_samples):
        t = k * sample_time
        y = hardware.read_angle()
        r, rd, rdd = (float(v) for v in reference_at(t_ref, t))
        if state is None:
            state = ctrl.init(y)
        u, state = ctrl.update(state, y, (r, rd, rdd), sample_time)
        hardware.write_command(u)
        log.time[k], log.reference[k], log.angle[k], log.command[k] = t, r, y, u
        due = start + (k + 1) * sample_time
        now = clock()
        log.late[k] = now > due
        if now < due:
            sleep(due - now)
    return log
