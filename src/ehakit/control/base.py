"""What every controller provides, and the packed layout the compiled kernels read.

A controller is an immutable settings object. Its state is explicit data: :meth:`init`
makes it, :meth:`update` consumes one measurement and returns the command and the new
state, so the same object drives a simulation, a batch, a replay or a real rig. Every
controller carries an ESMO; for the model-free baselines it only monitors.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np

from ehakit.observers.esmo import ESMO
from ehakit.params.rig import ModelParams
from ehakit.params.spec import ParameterError, replace_checked, spec, validate

# Packed controller vector: [kind, u_limit, e_scale, u_scale, gains...]
KIND, ULIM, ESCALE, USCALE, GAINS = 0, 1, 2, 3, 4
N_CTRL = 12
N_CTRL_STATE = 4

GAIN_UNITS = {
    # name: (error scale from rad, output scale to rad/s)
    "rad-rad/s": (1.0, 1.0),
    "deg-rad/s": (180.0 / math.pi, 1.0),
    "deg-rpm": (180.0 / math.pi, 2.0 * math.pi / 60.0),
    "rad-rpm": (1.0, 2.0 * math.pi / 60.0),
}


class ControllerState(NamedTuple):
    """Explicit controller state: its own memory and the observer's estimate."""

    memory: np.ndarray
    estimate: np.ndarray


def check_gain_units(value: str) -> tuple[float, float]:
    """Scales for a baseline's gain reading; raise naming the allowed readings."""
    if value not in GAIN_UNITS:
        raise ParameterError(f"controller.gain_units = {value!r}; allowed: {', '.join(GAIN_UNITS)}")
    return GAIN_UNITS[value]


@dataclass(frozen=True)
class Controller:
    """Base of all controllers. Subclasses declare gains and :meth:`_gains`."""

    kind: ClassVar[int]
    name: ClassVar[str]

    u_limit: float = spec(
        math.inf,
        0,
        math.inf,
        "rad/s",
        "command saturation known to the controller (inf: take the rig's pump limit)",
        lo_open=True,
    )
    observer: ESMO = dataclasses.field(default_factory=ESMO)
    model: ModelParams = dataclasses.field(default_factory=ModelParams)

    def __post_init__(self) -> None:
        validate(self, "controller.")

    def _gains(self) -> list[float]:
        raise NotImplementedError

    def _scales(self) -> tuple[float, float]:
        return 1.0, 1.0

    def pack(self) -> np.ndarray:
        """Packed float64 vector read by :func:`ehakit.control.sample.control_sample`."""
        e_scale, u_scale = self._scales()
        vec = np.zeros(N_CTRL)
        vec[:GAINS] = [self.kind, self.u_limit, e_scale, u_scale]
        gains = self._gains()
        vec[GAINS : GAINS + len(gains)] = gains
        return vec

    def init(self, y0: float) -> ControllerState:
        """Fresh state for a run whose first measured angle is ``y0`` [rad]."""
        return ControllerState(np.zeros(N_CTRL_STATE), self.observer.initial_estimate(y0))

    @functools.cached_property
    def _kernel_vectors(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Packed (controller, model, observer) vectors, built once per settings object so a
        real-time loop does not repack them every sample."""
        from ehakit.model import pack_model

        return self.pack(), pack_model(self.model), self.observer.pack()

    def update(
        self, state: ControllerState, y: float, ref: tuple[float, float, float], ts: float
    ) -> tuple[float, ControllerState]:
        """One sample: measured angle ``y`` [rad], reference (angle, rate, acceleration)
        [rad, rad/s, rad/s²], period ``ts`` [s]. Returns the pump command [rad/s] and the
        next state; ``state`` itself is not modified."""
        from ehakit.control.sample import control_sample

        memory = state.memory.copy()
        estimate = state.estimate.copy()
        u, _ = control_sample(
            *self._kernel_vectors,
            memory,
            estimate,
            float(y),
            float(ref[0]),
            float(ref[1]),
            float(ref[2]),
            float(ts),
        )
        return float(u), ControllerState(memory, estimate)

    def with_overrides(self, overrides: dict[str, Any]) -> Controller:
        """Copy with ``{"k1": 90, "observer.eta": 3, "model.Ct": 1e-12}`` applied."""
        own: dict[str, Any] = {}
        nested: dict[str, dict[str, Any]] = {"observer": {}, "model": {}}
        for key, value in overrides.items():
            head, _, rest = key.partition(".")
            if rest and head in nested:
                nested[head][rest] = value
            else:
                own[key] = value
        for head, values in nested.items():
            if values:
                own[head] = replace_checked(getattr(self, head), f"controller.{head}.", **values)
        return replace_checked(self, "controller.", **own)

    def to_dict(self) -> dict:
        """Plain-data settings, as written to result files and TOML gain files."""
        out = dataclasses.asdict(self)
        out["name"] = self.name
        return out
