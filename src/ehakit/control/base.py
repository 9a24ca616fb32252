"""What every controller declares and provides; the contract a new controller follows.

A controller is an immutable settings object (a frozen dataclass whose numeric fields are
made with :func:`ehakit.params.spec.spec`: unit, range and reason, validated on
construction). Its state is explicit data: :meth:`Controller.init` makes it,
:meth:`Controller.update` consumes one measurement and returns the command and the new
state, so the same object drives a simulation, a batch, a replay or a real rig.

Writing a controller (the built-ins in this package follow exactly these rules)
--------------------------------------------------------------------------------
Subclass :class:`Controller` as a ``@dataclass(frozen=True)`` and declare:

``name`` : ClassVar[str]
    Registry name: lower case letters, digits, ``-`` and ``_`` (``ehakit simulate -c NAME``).
``step`` : staticmethod
    The control law, one sample, with the fixed signature of
    :mod:`ehakit.control.interface`::

        step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v) -> u

    ``settings[0]`` is ``u_limit`` [rad/s] (the rig's pump limit when the controller sets
    none) and ``settings[1:]`` are :meth:`values`; update ``memory`` in place; return the
    pump-speed command [rad/s]. It is compiled once with numba and cached on disk.
``memory_size`` : ClassVar[int]
    Slots of ``memory`` the step uses (checked: a step that reads or writes past them is
    refused with an error naming the controller).
``uses_observer`` : ClassVar[str | None]
    Name of the observer whose estimate the law reads (``"esmo"``), or None if the law
    reads no estimate. The ``observer`` field holds the observer object: set its default
    to None to run without one (the built-in baselines keep the ESMO as a monitor).
``simulator_only`` : ClassVar[bool]
    True if the step reads ``truth`` (the true plant state, NaN on a rig). The real-time
    runtime refuses such a controller. False for every built-in.
``linear_states`` : ClassVar[tuple[tuple[int, str, float], ...]]
    For the analysis (``ehakit analyze``): the memory slots that are dynamic states, as
    ``(slot, name, typical magnitude)``; ``flag_slots`` lists slots set to 1.0 once the
    controller has started. ``linearizable`` (default True) with ``not_linearizable``
    (the reason) refuses a law the finite-difference linearisation cannot treat.
``search_space`` : classmethod, optional
    The tuned settings for ``ehakit tune`` (a tuple of :class:`ehakit.params.search.Gain`).
``values`` : method, optional
    The numbers the step reads after ``u_limit``; default: the numeric fields the
    subclass declares, in order (bools as 0/1).
``initial_memory`` : method, optional
    Memory at the first sample (default zeros).

The first line of the class docstring is the help shown by ``ehakit list``. Register the
class with :func:`ehakit.register_controller` (or an ``ehakit.controllers`` entry point,
or ``-c path/to/file.py:ClassName``). docs/controllers.md walks through an example.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, ClassVar, NamedTuple

import numpy as np

from ehakit.observers.base import NoObserver, Observer, numeric_values
from ehakit.observers.esmo import ESMO
from ehakit.params.rig import ModelParams
from ehakit.params.spec import ParameterError, replace_checked, spec, validate

# settings[ULIM] is the command limit of every controller; its own values follow.
ULIM = 0

GAIN_UNITS = {
    # name: (error scale from rad, output scale to rad/s)
    "rad-rad/s": (1.0, 1.0),
    "deg-rad/s": (180.0 / math.pi, 1.0),
    "deg-rpm": (180.0 / math.pi, 2.0 * math.pi / 60.0),
    "rad-rpm": (1.0, 2.0 * math.pi / 60.0),
}
_BASE_FIELDS = ("u_limit", "observer", "model")
_NO_OBSERVER = NoObserver()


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
    """Base of all controllers. See the module docstring for the contract."""

    name: ClassVar[str] = ""
    memory_size: ClassVar[int] = 0
    uses_observer: ClassVar[str | None] = None
    simulator_only: ClassVar[bool] = False
    linearizable: ClassVar[bool] = True
    not_linearizable: ClassVar[str] = ""
    linear_states: ClassVar[tuple[tuple[int, str, float], ...]] = ()
    flag_slots: ClassVar[tuple[int, ...]] = ()

    u_limit: float = spec(
        math.inf,
        0,
        math.inf,
        "rad/s",
        "command saturation known to the controller (inf: take the rig's pump limit)",
        lo_open=True,
    )
    observer: Observer | None = dataclasses.field(default_factory=ESMO)
    model: ModelParams = dataclasses.field(default_factory=ModelParams)

    def __post_init__(self) -> None:
        validate(self, "controller.")
        need = type(self).uses_observer
        if need is not None and (self.observer is None or self.observer.name != need):
            got = "none" if self.observer is None else repr(self.observer.name)
            raise ParameterError(
                f"controller {self.name!r} reads the {need!r} observer's estimate; "
                f"its observer is {got}"
            )

    # ----- what the step reads -----------------------------------------------------------
    def values(self) -> list[float]:
        """The numbers the step reads as ``settings[1:]``, in order."""
        return numeric_values(self, skip=_BASE_FIELDS)

    def pack(self) -> np.ndarray:
        """The ``settings`` vector: ``[u_limit, *values()]`` (float64)."""
        return np.array([self.u_limit, *self.values()], dtype=np.float64)

    @property
    def active_observer(self) -> Observer:
        """The observer that runs (a :class:`NoObserver` if ``observer`` is None)."""
        return _NO_OBSERVER if self.observer is None else self.observer

    def initial_memory(self, y0: float) -> np.ndarray:
        """Memory at the first sample, whose measured angle is ``y0`` [rad] (zeros)."""
        return np.zeros(self.memory_size)

    def steady_memory(self, rate: float, xh3: float, pump: float) -> np.ndarray:
        """Memory at steady sliding at ``rate`` [rad/s] with the ESMO's pressure term
        ``xh3`` [rad/s²] and pump speed ``pump`` [rad/s], for the analysis' operating
        points. Default: zeros, with ``flag_slots`` set to 1."""
        memory = np.zeros(self.memory_size)
        memory[list(self.flag_slots)] = 1.0
        return memory

    @classmethod
    def compiled_step(cls):
        """The compiled step (once per class, cached on disk)."""
        return _compiled_step(cls)

    def parts(self):
        """``(step, correct, predict)``: the three compiled functions the loops call."""
        return (self.compiled_step(), *type(self.active_observer).parts())

    # ----- state and one sample ----------------------------------------------------------
    def init(self, y0: float) -> ControllerState:
        """Fresh state for a run whose first measured angle is ``y0`` [rad]."""
        memory = np.ascontiguousarray(self.initial_memory(y0), dtype=np.float64)
        if memory.shape != (self.memory_size,):
            raise ParameterError(
                f"controller {self.name!r}: initial_memory gives {memory.shape[0]} slots, "
                f"memory_size declares {self.memory_size}"
            )
        estimate = np.ascontiguousarray(self.active_observer.initial_estimate(y0), dtype=np.float64)
        return ControllerState(memory, estimate)

    @functools.cached_property
    def _kernel_vectors(self) -> tuple:
        """Compiled parts and packed (settings, model, observer) vectors, built once per
        settings object so a real-time loop does not repack them every sample."""
        from ehakit.model import pack_model

        return (*self.parts(), self.pack(), pack_model(self.model), self.active_observer.pack())

    @functools.cached_property
    def _sample(self):
        """The compiled sample with this controller's parts bound in
        (:func:`ehakit.control.sample.bound_sample`) and its packed vectors."""
        from ehakit.control.sample import bound_sample

        step, correct, predict, *vectors = self._kernel_vectors
        return bound_sample(step, correct, predict), tuple(vectors)

    def update(
        self,
        state: ControllerState,
        y: float,
        ref: tuple[float, float, float],
        ts: float,
        truth: np.ndarray | None = None,
    ) -> tuple[float, ControllerState]:
        """One sample: measured angle ``y`` [rad], reference (angle, rate, acceleration)
        [rad, rad/s, rad/s²], period ``ts`` [s]. Returns the pump command [rad/s] and the
        next state; ``state`` itself is not modified. ``truth`` (the true plant state, for
        a simulator) defaults to NaN, as on a real rig. The first call in a process
        compiles the sample for this controller's parts (a fraction of a second); each
        call after costs a few µs."""
        from ehakit.control.sample import TRUTH_ON_RIG

        sample, (c, m, o) = self._sample
        memory = state.memory.copy()
        estimate = state.estimate.copy()
        t = TRUTH_ON_RIG if truth is None else np.ascontiguousarray(truth, dtype=np.float64)
        try:
            u, _ = sample(
                c, m, o, memory, estimate, t, float(y), float(ref[0]), float(ref[1]),
                float(ref[2]), float(ts),
            )  # fmt: skip
        except Exception as exc:  # a plug-in's step indexed outside its arrays, or raised
            from ehakit.control.guard import Parts, update_failure

            if not Parts.of(self).any_plugin:
                raise
            raise update_failure(self, exc, state, truth, y, ref, ts) from None
        return float(u), ControllerState(memory, estimate)

    # ----- settings ----------------------------------------------------------------------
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
                if getattr(self, head) is None:
                    raise ParameterError(
                        f"controller {self.name!r} has no {head}; cannot set "
                        f"controller.{head}.{next(iter(values))}"
                    )
                own[head] = replace_checked(getattr(self, head), f"controller.{head}.", **values)
        return replace_checked(self, "controller.", **own)

    def to_dict(self) -> dict:
        """Plain-data settings, as written to result files and TOML gain files."""
        out = dataclasses.asdict(self)
        out["name"] = self.name
        return out

    @classmethod
    def help(cls) -> str:
        """One line of help: the first line of the class docstring."""
        return ((cls.__doc__ or "").strip().splitlines() or [""])[0]


@functools.cache
def _compiled_step(cls):
    from ehakit.control.interface import STEP_ARGS, STEP_SIGNATURE, compile_part, is_builtin

    step = getattr(cls, "step", None)
    if step is None:
        from ehakit.control.interface import PluginError

        raise PluginError(f"controller {cls.name!r} declares no step")
    label = f"controller {cls.name!r}: step"
    return compile_part(step, STEP_SIGNATURE, STEP_ARGS, label, builtin=is_builtin(cls))
