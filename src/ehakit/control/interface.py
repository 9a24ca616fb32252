"""The step contract: the one fixed signature every compiled controller and observer has.

ehakit's compiled loops (the single-run engine, the batch lanes, :meth:`Controller.update`
for a rig, the analysis map) are compiled and cached **once**. They take the controller's
step and the observer's two parts as first-class function values
(``numba.types.FunctionType``) of the signatures below, and call them once a sample. A new
controller therefore compiles only its own step (a fraction of a second, cached on disk
like the kernels), never the loop.

Controller step::

    step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v) -> u

=============  ==========================  ===============================================
argument       type                        meaning
=============  ==========================  ===============================================
``settings``   float64[::1], read          ``[u_limit, *controller.values()]``: the
                                           command limit [rad/s] then the controller's own
                                           numbers, in the order its ``values()`` gives
``model``      float64[::1], read          the packed design model (:mod:`ehakit.model`:
                                           pass it to ``f1``, ``f2``, ``g2``)
``memory``     float64[::1], read/write    the controller's own state, ``memory_size``
                                           slots, updated in place
``estimate``   float64[::1], read          the observer's estimate (ESMO: x^1, x^2, x^3,
                                           x^e); empty without an observer
``truth``      readonly float64[::1]       the true plant state [theta, omega, P1, P2, n]
                                           [rad, rad/s, Pa, Pa, rad/s] at this sample in a
                                           simulation; **NaN on a real rig**. Only a
                                           controller declared ``simulator_only`` may read it
``y``          float64                     measured angle [rad]
``r, rd, rdd`` float64                     reference angle, rate, acceleration
                                           [rad, rad/s, rad/s²]
``ts``         float64                     sample period [s]
``v``          float64                     the observer's correction (ESMO: the switching
                                           injection [rad/s]); 0 without an observer
returns        float64                     the pump-speed command [rad/s]
=============  ==========================  ===============================================

Observer parts (``estimate`` is the observer's, read/write)::

    correct(settings, model, estimate, y) -> v             # before the control law
    predict(settings, model, estimate, y, u, ts) -> 0.0    # after it: advance to t + ts

Each sample runs ``v = correct(...)``, ``u = step(...)``, ``predict(..., u, ts)``
(:func:`ehakit.control.sample.control_sample`).

Rules a step must keep (checked where they can be): index no slot beyond its arrays
(``memory_size`` for ``memory``, ``estimate_size`` for an observer's ``estimate``): a step
that is not one of ehakit's own is compiled with numba's bounds check, so it *cannot*
write or read outside its arrays (in a batch: another run's memory); the first index out
of range stops the run with one line naming the plug-in, the array, the slot and the time
(:mod:`ehakit.control.guard`); return a finite command (a NaN stops the run with an error
naming the controller); no Python objects, no allocation per sample if you want speed; no
global state (batches run controllers on several threads).

Steps are plain Python functions compiled here with ``numba.njit(signature,
cache=True, nogil=True)`` (plus ``boundscheck=True`` for plug-ins: measured cost in
docs/controllers.md); a function that numba already compiled (``@numba.njit``) is
recompiled from its Python source with the fixed signature. ``cache=True`` needs the
function's source file: a function typed at a ``python -c`` prompt or in a notebook cell
is compiled uncached (with a warning) and recompiles in every process.
"""

from __future__ import annotations

import inspect
import warnings
from collections.abc import Callable
from typing import Any

import numba
from numba import types

import ehakit._jit  # noqa: F401  (sets the kernel cache folder before anything compiles)
from ehakit.params.spec import ParameterError

VECTOR = types.float64[::1]
READONLY = types.Array(types.float64, 1, "C", readonly=True)
F8 = types.float64

#: ``step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v) -> u``
STEP_SIGNATURE = F8(VECTOR, VECTOR, VECTOR, VECTOR, READONLY, F8, F8, F8, F8, F8, F8)
#: ``correct(settings, model, estimate, y) -> v``
CORRECT_SIGNATURE = F8(VECTOR, VECTOR, VECTOR, F8)
#: ``predict(settings, model, estimate, y, u, ts) -> 0.0``
PREDICT_SIGNATURE = F8(VECTOR, VECTOR, VECTOR, F8, F8, F8)

STEP_TYPE = types.FunctionType(STEP_SIGNATURE)
CORRECT_TYPE = types.FunctionType(CORRECT_SIGNATURE)
PREDICT_TYPE = types.FunctionType(PREDICT_SIGNATURE)

STEP_ARGS = ("settings", "model", "memory", "estimate", "truth", "y", "r", "rd", "rdd", "ts", "v")
CORRECT_ARGS = ("settings", "model", "estimate", "y")
PREDICT_ARGS = ("settings", "model", "estimate", "y", "u", "ts")


class PluginError(ParameterError):
    """A controller or observer plug-in is unusable; the message names it."""


def _first_line(exc: BaseException) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    # numba's typing errors start with a banner line; the cause is usually the next one.
    useful = [ln for ln in lines if not ln.startswith("Failed in nopython mode")]
    return (useful or lines or [type(exc).__name__])[0][:300]


def _cacheable(func: Callable) -> bool:
    try:
        path = inspect.getsourcefile(func)
        inspect.getsource(func)
    except (OSError, TypeError):
        return False
    return path is not None and not path.startswith("<")


def is_builtin(cls: type) -> bool:
    """Is ``cls`` one of ehakit's own classes (its parts compiled without the bounds check)."""
    return cls.__module__.split(".")[0] == "ehakit"


def compile_part(
    func: Any, signature, arg_names: tuple[str, ...], label: str, builtin: bool = False
) -> Any:
    """Compile ``func`` with the fixed ``signature``; raise :class:`PluginError` naming
    ``label`` (e.g. ``"controller 'mine': step"``) if it does not fit. A part that is not
    ``builtin`` is compiled with numba's bounds check on every array index."""
    if isinstance(func, numba.core.registry.CPUDispatcher):
        if signature.args in func.signatures and getattr(func, "_ehakit_part", False):
            return func
        func = func.py_func
    if not callable(func):
        raise PluginError(f"{label} is not a function ({type(func).__name__})")
    try:
        params = list(inspect.signature(func).parameters)
    except (TypeError, ValueError):
        params = None
    if params is not None and len(params) != len(arg_names):
        raise PluginError(
            f"{label} takes {len(params)} arguments ({', '.join(params)}); "
            f"the contract is ({', '.join(arg_names)})"
        )
    cache = _cacheable(func)
    if not cache:
        warnings.warn(
            f"{label}: its source file cannot be found (defined in `python -c` or a "
            "notebook?), so it is compiled without the disk cache and recompiles in every "
            "process; put it in a .py file to cache it",
            stacklevel=3,
        )
    try:
        compiled = numba.njit(
            signature, cache=cache, nogil=True, fastmath=False, error_model="numpy",
            boundscheck=not builtin,
        )(func)  # fmt: skip
    except Exception as exc:  # numba's typing and lowering errors have many classes
        first = _first_line(exc)
        if "No conversion from none to float64" in first:
            raise PluginError(
                f"{label} returns None on some path (no return statement, or a bare "
                "`return`): it must return a float on every path"
            ) from None
        raise PluginError(f"{label} does not compile with the contract's types: "
                          f"{first}") from None  # fmt: skip
    compiled._ehakit_part = True
    return compiled


__all__ = [
    "CORRECT_SIGNATURE",
    "PREDICT_SIGNATURE",
    "STEP_SIGNATURE",
    "PluginError",
    "compile_part",
    "is_builtin",
]
