"""What a plug-in's step did wrong, said in one line: the slot it indexed, or what it raised.

A step that is not one of ehakit's own (a plug-in: a file, an entry point, a class
registered from Python) is compiled with numba's ``boundscheck=True``
(:func:`ehakit.control.interface.compile_part`): every index into ``settings``, ``model``,
``memory``, ``estimate`` and ``truth`` is checked, so the step cannot write or read outside
its own arrays (in a batch: another lane's memory). A violation raises numba's
``IndexError("index is out of bounds")``, which names no slot; and a step may raise an
exception of its own. Either propagates out of the compiled loop.

To name the slot and the sample, the failing sample is run again in plain Python
(:func:`python_sample`: the step's Python source on views of the same numbers that check
every index and name their array), and :func:`describe` turns what happened into the one
line of a :class:`~ehakit.control.interface.PluginError`. A whole run is replayed by
:func:`ehakit.sim.run.diagnose_fault` with this sample.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehakit.control.interface import PluginError, is_builtin

#: What each array of the step contract holds, for the message (``{decl}`` is filled in).
ARRAYS = {
    "settings": "its settings vector ([u_limit, *values()], {n} numbers)",
    "model": "the packed design model ({n} numbers)",
    "memory": "its memory (memory_size = {n})",
    "estimate": "the observer's estimate (estimate_size = {n})",
    "truth": "the plant state truth ({n} numbers)",
}


class SlotError(IndexError):
    """An index outside a checked array (raised by :class:`Checked`)."""

    def __init__(self, array: str, index: int, size: int, verb: str):
        self.array, self.index, self.size, self.verb = array, index, size, verb
        super().__init__(f"{verb} {array}[{index}] outside its {size} slots")


class Checked(np.ndarray):
    """A 1-D float64 view that checks every integer index and names its array."""

    label = "array"

    def __array_finalize__(self, obj):
        self.label = getattr(obj, "label", "array")

    def _check(self, index, verb: str) -> None:
        i = index[0] if isinstance(index, tuple) and len(index) == 1 else index
        if isinstance(i, (int, np.integer)) and not -self.shape[0] <= int(i) < self.shape[0]:
            raise SlotError(self.label, int(i), self.shape[0], verb)

    def __getitem__(self, index):
        self._check(index, "read")
        return np.ndarray.__getitem__(self, index)

    def __setitem__(self, index, value):
        self._check(index, "wrote")
        np.ndarray.__setitem__(self, index, value)


def checked(array: np.ndarray, label: str) -> Checked:
    """``array`` (not copied) as a :class:`Checked` view named ``label``."""
    view = np.asarray(array).view(Checked)
    view.label = label
    return view


@dataclass(frozen=True)
class Parts:
    """A controller's three parts as plain Python functions, and who wrote each:
    ``labels`` name them in messages; a built-in part is called compiled."""

    step: object
    correct: object
    predict: object
    labels: tuple[str, str, str]
    builtin: tuple[bool, bool, bool]

    @classmethod
    def of(cls, controller) -> Parts:
        """The parts of ``controller`` (its step, its active observer's correct/predict)."""
        step, correct, predict = controller.parts()
        obs = type(controller.active_observer)
        flags = (is_builtin(type(controller)), is_builtin(obs), is_builtin(obs))
        funcs = [
            part if flag else getattr(part, "py_func", part)
            for part, flag in zip((step, correct, predict), flags, strict=True)
        ]
        labels = (
            f"controller {controller.name!r}: its step",
            f"observer {obs.name!r}: its correct",
            f"observer {obs.name!r}: its predict",
        )
        return cls(funcs[0], funcs[1], funcs[2], labels=labels, builtin=flags)

    @property
    def any_plugin(self) -> bool:
        return not all(self.builtin)


def python_sample(parts: Parts, c, m, o, cs, xh, truth, y, r, rd, rdd, ts):
    """One controller sample in Python, as :func:`ehakit.control.sample.control_sample`
    computes it, with the plug-in parts on checked views. Returns ``(u, v)``; raises
    ``(label, exception)`` wrapped in :class:`PartFailed` naming the part that failed."""
    views = {}
    if parts.any_plugin:
        views = {n: checked(a, n) for n, a in (("settings", c), ("model", m), ("memory", cs),
                                               ("estimate", xh), ("truth", truth))}  # fmt: skip

    def call(i, func, *args):
        try:
            return func(*args)
        except Exception as exc:
            raise PartFailed(parts.labels[i], exc) from None

    ob_o = o if parts.builtin[1] else checked(o, "observer settings")
    ob_m = m if parts.builtin[1] else views["model"]
    ob_x = xh if parts.builtin[1] else views["estimate"]
    v = call(1, parts.correct, ob_o, ob_m, ob_x, y)
    if parts.builtin[0]:
        u = call(0, parts.step, c, m, cs, xh, truth, y, r, rd, rdd, ts, v)
    else:
        s = views
        u = call(0, parts.step, s["settings"], s["model"], s["memory"], s["estimate"],
                 s["truth"], y, r, rd, rdd, ts, v)  # fmt: skip
    call(2, parts.predict, ob_o, ob_m, ob_x, y, u, ts)
    return u, v


class PartFailed(Exception):
    """A part raised in :func:`python_sample` (or a plain-Python controller's ``update``):
    ``label`` names it, ``error`` is what, ``time`` [s] when (if known)."""

    def __init__(self, label: str, error: BaseException, time: float | None = None):
        self.label, self.error, self.time = label, error, time
        super().__init__(f"{label}: {error}")


class ContractError(TypeError):
    """A part broke the contract's shape (e.g. ``update`` returned no ``(u, state)``)."""


def describe(failure: PartFailed, sizes: dict[str, int], when: str = "") -> str:
    """The one-line message for a part that failed (``when``: e.g. ``" at t = 0.5 s"``;
    default: the failure's own time, if known)."""
    exc = failure.error
    if not when and failure.time is not None:
        when = f" at t = {failure.time:.4f} s"
    if isinstance(exc, ContractError):
        return f"{failure.label} {exc}{when}"
    if isinstance(exc, SlotError):
        held = ARRAYS.get(exc.array, exc.array).format(n=sizes.get(exc.array, exc.size))
        return (
            f"{failure.label} {exc.verb} {exc.array}[{exc.index}]{when}, outside {held}: "
            "a step may index only its own arrays"
        )
    if isinstance(exc, TypeError) and "NoneType" in str(exc):
        return f"{failure.label} returned None{when} (it must return the command, a float)"
    text = str(exc).splitlines()[0] if str(exc) else ""
    return f"{failure.label} raised {type(exc).__name__}{': ' + text if text else ''}{when}"


def compiled_failure(parts: Parts, exc: BaseException) -> str:
    """The message when a compiled loop raised ``exc`` and no replay named the slot."""
    who = " or ".join(lbl for lbl, b in zip(parts.labels, parts.builtin, strict=True) if not b)
    if isinstance(exc, IndexError):
        return (
            f"{who} indexed outside its arrays (numba's bounds check: {exc}); a step may index "
            "only its own memory and estimate"
        )
    return f"{who} raised {type(exc).__name__}: {exc}"


def update_failure(controller, exc: BaseException, state, truth, y, ref, ts) -> PluginError:
    """The :class:`PluginError` for :meth:`Controller.update` whose compiled sample raised
    ``exc``: the sample is replayed in Python on copies of ``state`` to name the slot."""
    from ehakit.model import pack_model

    parts = Parts.of(controller)
    cs, xh = state.memory.copy(), state.estimate.copy()
    c, m, o = controller.pack(), pack_model(controller.model), controller.active_observer.pack()
    t = np.full(5, math.nan) if truth is None else np.array(truth, dtype=float)
    r, rd, rdd = (float(v) for v in ref)
    try:
        python_sample(parts, c, m, o, cs, xh, t, float(y), r, rd, rdd, float(ts))
    except PartFailed as failed:
        return PluginError(describe(failed, sizes(c, m, cs, xh, t)))
    return PluginError(compiled_failure(parts, exc))


def sizes(c, m, cs, xh, truth) -> dict[str, int]:
    """The declared length of each array of the step contract."""
    return {"settings": len(c), "model": len(m), "memory": len(cs), "estimate": len(xh),
            "truth": len(truth)}  # fmt: skip


__all__ = [
    "Checked",
    "ContractError",
    "PartFailed",
    "Parts",
    "SlotError",
    "checked",
    "compiled_failure",
    "describe",
    "python_sample",
    "update_failure",
]
