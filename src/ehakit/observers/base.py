"""What every observer declares: settings, estimate size, and its two compiled parts.

An observer is a frozen dataclass of validated settings (fields made with
:func:`ehakit.params.spec.spec`) and two plain functions that ehakit compiles with the
fixed signatures of :mod:`ehakit.control.interface`::

    correct(settings, model, estimate, y) -> v            # at the sample, before the law
    predict(settings, model, estimate, y, u, ts) -> 0.0   # advance the estimate by ts

Declare, as class attributes:

``name``
    Registry name (lower case), e.g. ``"esmo"``.
``estimate_size``
    Slots of the estimate array; ``estimate_names`` names them (analysis, logs).
``correct``, ``predict``
    The two parts, as ``staticmethod``.

and override :meth:`values` (the numbers the parts read as ``settings``; default: the
numeric fields in order), :meth:`initial_estimate` and :meth:`pre_run_warnings` (its own
stability limits at a sample time, checked before every run) if needed. Register with
:func:`ehakit.register_observer`. The first four estimate slots are logged as
``xh1, xh2, xh3, xhe`` (NaN where the estimate is shorter).
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ehakit.params.spec import validate


def numeric_values(obj, skip: tuple[str, ...] = ()) -> list[float]:
    """The numeric (float, int, bool) fields of a dataclass, in declaration order."""
    out = []
    for f in dataclasses.fields(obj):
        if f.name in skip:
            continue
        value = getattr(obj, f.name)
        if isinstance(value, (bool, int, float)):
            out.append(float(value))
    return out


@dataclass(frozen=True)
class Observer:
    """Base of all observers. See the module docstring for the contract."""

    name: ClassVar[str] = ""
    estimate_size: ClassVar[int] = 0
    estimate_names: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        validate(self, "observer.")

    def values(self) -> list[float]:
        """The numbers ``correct``/``predict`` read as ``settings``, in order."""
        return numeric_values(self)

    def pack(self) -> np.ndarray:
        """Packed float64 settings vector read by the compiled parts."""
        return np.array(self.values(), dtype=np.float64)

    def pre_run_warnings(self, sample_time: float) -> list[str]:
        """Warnings (sentences) about settings outside the observer's stable range at the
        controller's ``sample_time`` [s]; the pre-run checks print them. Default: none."""
        return []

    def initial_estimate(self, y0: float) -> np.ndarray:
        """Estimate at the first sample, whose measured angle is ``y0`` [rad]: zeros with
        the angle in slot 0 (if there is a slot)."""
        est = np.zeros(self.estimate_size)
        if self.estimate_size:
            est[0] = y0
        return est

    @classmethod
    def parts(cls):
        """The compiled ``(correct, predict)`` (compiled once per class, cached on disk)."""
        return _compiled_parts(cls)


@functools.cache
def _compiled_parts(cls):
    from ehakit.control.interface import (
        CORRECT_ARGS,
        CORRECT_SIGNATURE,
        PREDICT_ARGS,
        PREDICT_SIGNATURE,
        compile_part,
        is_builtin,
    )

    label = f"observer {cls.name!r}"
    own = is_builtin(cls)
    correct = compile_part(
        cls.correct, CORRECT_SIGNATURE, CORRECT_ARGS, f"{label}: correct", builtin=own
    )
    predict = compile_part(
        cls.predict, PREDICT_SIGNATURE, PREDICT_ARGS, f"{label}: predict", builtin=own
    )
    return correct, predict


def _no_correct(o, m, est, y):
    return 0.0


def _no_predict(o, m, est, y, u, ts):
    return 0.0


@dataclass(frozen=True)
class NoObserver(Observer):
    """No observer: an empty estimate, no correction (v = 0)."""

    name: ClassVar[str] = "none"
    correct = staticmethod(_no_correct)
    predict = staticmethod(_no_predict)
