"""The registries of controllers and observers, and the ways plug-ins get into them.

Three doors, one check:

* :func:`register_controller` / :func:`register_observer` from Python;
* the entry-point group ``ehakit.controllers`` of any installed package (each entry point
  names a :class:`Controller` or :class:`Observer` subclass), read on first lookup;
* ``path/to/file.py:ClassName`` wherever a controller name is accepted.

Names are unique, decided by one rule whatever the order of loading: the built-ins first,
then the installed plug-ins (entry points, read before any other plug-in is registered),
then files and :func:`register_controller` calls. A later class that takes a name already
registered by another class is refused with an error naming both (a file's ``MyPD`` named
``mypd`` beside an installed ``mypd`` is an error, never a silent choice).

Every plug-in is checked when it is first used (:func:`check_controller`): its declaration,
the compile of its step against the fixed signature (with numba's bounds check: a plug-in
cannot index outside its arrays), and a short probe run (a step that indexes outside its
arrays, raises, or returns NaN is refused, naming the array and the slot). Every failure
is a :class:`PluginError` naming the plug-in: never a numba traceback.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import importlib.util
import math
import re
import sys
from pathlib import Path

import numpy as np

from ehakit.control.base import Controller
from ehakit.control.interface import PluginError, is_builtin
from ehakit.observers.base import NoObserver, Observer
from ehakit.params.spec import ParameterError

ENTRY_POINT_GROUP = "ehakit.controllers"
#: The paper's four controllers, in the order of its tables (``reproduce``'s default).
PAPER_CONTROLLERS = ("esmobc", "pid", "pidvff", "stw")
NAME = re.compile(r"^[a-z][a-z0-9_-]*$")

CONTROLLERS: dict[str, type[Controller]] = {}
"""Registered controller classes by name: the built-ins, entry-point plug-ins and every
class passed to :func:`register_controller`."""
OBSERVERS: dict[str, type[Observer]] = {}
#: Where each registered plug-in came from (for a name clash): name -> description.
ORIGINS: dict[str, str] = {}
#: Entry points that failed to load: name -> message (reported when asked for).
BROKEN: dict[str, str] = {}
_loaded_entry_points = False


def _check_name(kind: str, cls: type, table: dict) -> str:
    name = getattr(cls, "name", "")
    if not isinstance(name, str) or not NAME.match(name):
        raise PluginError(
            f"{kind} class {cls.__qualname__} has name {name!r}; give it a class attribute "
            "name = 'lowercase-name' (letters, digits, - and _)"
        )
    old = table.get(name)
    if old is not None and old is not cls and _identity(old) != _identity(cls):
        raise PluginError(
            f"{kind} name clash: {name!r} is already {_origin(old)}; {_origin(cls)} "
            "declares the same name: give one of them another class attribute name = '...'"
        )
    return name


def _origin(cls: type) -> str:
    """Where a class comes from, for a message: its entry point or its file."""
    name = getattr(cls, "name", "")
    known = ORIGINS.get(name)
    if known and CONTROLLERS.get(name, OBSERVERS.get(name)) is cls:
        return known
    where = _identity(cls)[0]
    path = f" in {where}" if where else ""
    return f"{cls.__module__}.{cls.__qualname__}{path}"


def _identity(cls: type) -> tuple:
    """Same class loaded twice (a file imported again): same file and qualified name."""
    try:
        path = sys.modules[cls.__module__].__file__
    except (KeyError, AttributeError):
        path = None
    return (path, cls.__qualname__)


def register_controller(cls: type[Controller]) -> type[Controller]:
    """Add a :class:`Controller` subclass to the registry (usable as a class decorator).

    Checks the declaration now (name, sizes, observer, a frozen dataclass with defaults);
    the step is compiled and probed on first use. Raises :class:`PluginError`.
    """
    if not (isinstance(cls, type) and issubclass(cls, Controller)) or cls is Controller:
        raise PluginError(f"{cls!r} is not a subclass of ehakit.Controller")
    if not is_builtin(cls):
        load_entry_points()  # installed plug-ins hold their names first (module docstring)
    name = _check_name("controller", cls, CONTROLLERS)
    label = f"controller {name!r}"
    if not dataclasses.is_dataclass(cls) or "__dataclass_fields__" not in cls.__dict__:
        raise PluginError(f"{label}: decorate the class with @dataclass(frozen=True)")
    if not cls.__dataclass_params__.frozen:  # type: ignore[attr-defined]
        raise PluginError(f"{label}: the dataclass must be frozen (@dataclass(frozen=True))")
    size = cls.memory_size
    if isinstance(size, bool) or not isinstance(size, int) or size < 0:
        raise PluginError(f"{label}: memory_size must be a whole number >= 0, got {size!r}")
    if not getattr(cls, "python", False) and not callable(getattr(cls, "step", None)):
        raise PluginError(f"{label} declares no step (a staticmethod with the contract's "
                          "signature, see ehakit.control.interface)")  # fmt: skip
    if getattr(cls, "python", False):
        _check_python_signature(cls, label)
    if not isinstance(cls.simulator_only, bool):
        raise PluginError(f"{label}: simulator_only must be True or False")
    for slot, _, scale in cls.linear_states:
        if not 0 <= slot < size or not scale > 0:
            raise PluginError(f"{label}: linear_states slot {slot} (scale {scale}) is not "
                              f"a memory slot 0..{size - 1} with a positive scale")  # fmt: skip
    try:
        cls()
    except ParameterError:
        raise
    except Exception as exc:
        raise PluginError(f"{label}: its default settings do not construct: {exc}") from None
    CONTROLLERS[name] = cls
    return cls


#: What the engine passes to a plain-Python controller (docs/controllers.md).
PYTHON_CALLS = {
    "init": ("y0",),
    "update": ("state", "y", "ref", "ts", "truth"),
}


def _check_python_signature(cls: type, label: str) -> None:
    """A plain-Python controller's ``init(y0)`` and ``update(state, y, ref, ts, truth)``
    must take the arguments the engine passes (positionally)."""
    import inspect

    for method, args in PYTHON_CALLS.items():
        func = getattr(cls, method, None)
        if not callable(func):
            raise PluginError(f"{label} defines no {method} method (docs/controllers.md)")
        try:
            inspect.signature(func).bind(None, *args)
        except TypeError:
            try:
                shown = f"{method}{inspect.signature(func)}"
            except (TypeError, ValueError):
                shown = method
            raise PluginError(
                f"{label}: {shown} does not take the engine's call "
                f"{method}(self, {', '.join(args)}); e.g. def update(self, state, y, ref, ts, "
                "truth=None) -> (u, state) (docs/controllers.md)"
            ) from None
        except ValueError:
            continue  # no signature to read (a C function): the run reports a failure


def register_observer(cls: type[Observer]) -> type[Observer]:
    """Add an :class:`Observer` subclass to the registry (usable as a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Observer)) or cls is Observer:
        raise PluginError(f"{cls!r} is not a subclass of ehakit.Observer")
    if not is_builtin(cls):
        load_entry_points()
    name = _check_name("observer", cls, OBSERVERS)
    size = cls.estimate_size
    if isinstance(size, bool) or not isinstance(size, int) or size < 0:
        raise PluginError(f"observer {name!r}: estimate_size must be a whole number >= 0")
    for part in ("correct", "predict"):
        if not callable(getattr(cls, part, None)):
            raise PluginError(f"observer {name!r} declares no {part} (a staticmethod)")
    OBSERVERS[name] = cls
    return cls


# ----- discovery ---------------------------------------------------------------------------
def load_entry_points() -> None:
    """Register the controllers and observers of installed packages (once per process).

    A plug-in that fails to import is not fatal here: it is recorded in :data:`BROKEN` and
    its error is raised when it is asked for by name (``ehakit list`` shows it).
    """
    global _loaded_entry_points
    if _loaded_entry_points:
        return
    _loaded_entry_points = True
    for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP):
        where = f"plug-in {ep.name!r} (entry point {ep.value}"
        where += f" of {ep.dist.name})" if ep.dist is not None else ")"
        try:
            obj = ep.load()
        except (Exception, SystemExit) as exc:  # sys.exit() at import is a broken plug-in
            BROKEN[ep.name] = f"{where} does not import: {type(exc).__name__}: {exc}"
            continue
        try:
            _register_any(obj, where)
            ORIGINS.setdefault(getattr(obj, "name", ep.name), f"the installed {where}")
        except PluginError as exc:
            BROKEN[ep.name] = str(exc)


def _register_any(obj, where: str) -> None:
    if isinstance(obj, type) and issubclass(obj, Controller):
        register_controller(obj)
    elif isinstance(obj, type) and issubclass(obj, Observer):
        register_observer(obj)
    else:
        raise PluginError(f"{where} is {obj!r}, not a Controller or Observer subclass")


def load_file(spec: str) -> type[Controller]:
    """Import ``path/to/file.py:ClassName`` and register that controller class."""
    path_text, _, cls_name = spec.rpartition(":")
    path = Path(path_text)
    label = f"controller file {spec!r}"
    if not cls_name or not path_text.endswith(".py"):
        raise PluginError(f"{label}: expected path/to/file.py:ClassName")
    if not path.is_file():
        raise PluginError(f"{label}: no such file: {path}")
    module = _import_file(path.resolve(), label)
    cls = getattr(module, cls_name, None)
    if cls is None:
        known = [
            k
            for k, v in vars(module).items()
            if isinstance(v, type) and issubclass(v, Controller) and v is not Controller
        ]
        raise PluginError(f"{label}: {path} defines no {cls_name!r}; controllers in it: "
                          f"{', '.join(known) or 'none'}")  # fmt: skip
    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise PluginError(f"{label}: {cls_name} is not a subclass of ehakit.Controller")
    if CONTROLLERS.get(cls.name) is not cls:
        register_controller(cls)
    return cls


@functools.cache
def _import_file(path: Path, label: str):
    digest = hashlib.sha256(str(path).encode()).hexdigest()[:10]
    stem = re.sub(r"\W", "_", path.stem)
    mod_name = f"ehakit_user_{stem}_{digest}"
    spec = importlib.util.spec_from_file_location(mod_name, path)
    if spec is None or spec.loader is None:
        raise PluginError(f"{label}: cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[mod_name] = module
    try:
        spec.loader.exec_module(module)
    except PluginError:
        del sys.modules[mod_name]
        raise
    except (Exception, SystemExit) as exc:  # sys.exit() at import: an error, not our exit
        del sys.modules[mod_name]
        raise PluginError(
            f"{label} does not import: {type(exc).__name__}: {exc}".splitlines()[0]
        ) from None
    return module


def controller_class(name: str) -> type[Controller]:
    """The registered controller class ``name`` or a ``file.py:ClassName`` reference."""
    if ".py:" in name:
        return load_file(name)
    key = name.lower()
    if key in CONTROLLERS and is_builtin(CONTROLLERS[key]):
        return CONTROLLERS[key]  # a built-in name is never an installed plug-in's
    load_entry_points()
    if key in CONTROLLERS:
        return CONTROLLERS[key]
    if key in BROKEN:
        raise PluginError(BROKEN[key])
    raise ParameterError(
        f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)} "
        "(or path/to/file.py:ClassName)"
    )


def controller_names() -> list[str]:
    """Every registered controller name (built-ins first, then plug-ins)."""
    load_entry_points()
    return list(CONTROLLERS)


# ----- the probe ---------------------------------------------------------------------------
PROBE_SAMPLES = 20


def check_controller(ctrl: Controller) -> None:
    """Compile a plug-in's parts and probe them once per class (see module doc); ehakit's
    own controllers and observers are tested, not probed."""
    if is_builtin(type(ctrl)) and is_builtin(type(ctrl.active_observer)):
        return
    _probe(type(ctrl), type(ctrl.active_observer))  # type: ignore[arg-type]


@functools.cache
def _probe(cls: type[Controller], obs_cls: type[Observer]) -> None:
    """Run the compiled parts for :data:`PROBE_SAMPLES` samples with the default settings:
    a plug-in that indexes outside its arrays (bounds-checked, :mod:`ehakit.control.guard`),
    raises, or returns a non-finite command is refused naming it."""
    from ehakit.control.guard import (
        PartFailed,
        Parts,
        compiled_failure,
        describe,
        python_sample,
        sizes,
    )
    from ehakit.control.sample import update_sample
    from ehakit.model import pack_model

    label = f"controller {cls.name!r}"
    ctrl = cls()
    if type(ctrl.active_observer) is not obs_cls:
        ctrl = dataclasses.replace(ctrl, observer=None if obs_cls is NoObserver else obs_cls())
    ctrl = dataclasses.replace(ctrl, u_limit=2000.0) if math.isinf(ctrl.u_limit) else ctrl
    step, correct, predict = ctrl.parts()
    parts = Parts.of(ctrl)
    c, m, o = ctrl.pack(), pack_model(ctrl.model), ctrl.active_observer.pack()
    state = ctrl.init(0.05)
    mem, est = state.memory.copy(), state.estimate.copy()
    truth = np.array([0.05, 0.0, 3e6, 1e6, 0.0])
    for k in range(PROBE_SAMPLES):
        t = k * 1e-3
        y = 0.05 + 0.01 * math.sin(2 * math.pi * t)
        r = 0.05 + 0.02 * math.sin(2 * math.pi * t)
        sample = (truth, y, r, 0.04 * math.pi, 0.0, 1e-3)
        before = (mem.copy(), est.copy())
        try:
            u, _ = update_sample(step, correct, predict, c, m, o, mem, est, *sample)
        except Exception as exc:
            if not parts.any_plugin:
                raise
            when = f" at sample {k} of a probe run with its default settings"
            try:
                python_sample(parts, c, m, o, *before, *sample)
            except PartFailed as failed:
                raise PluginError(describe(failed, sizes(c, m, *before, truth), when)) from None
            raise PluginError(compiled_failure(parts, exc)) from None
        if not math.isfinite(u):
            raise PluginError(
                f"{label}: its step returned {u} at sample {k} of a probe run with its "
                "default settings (it must return a finite command)"
            )


__all__ = [
    "BROKEN",
    "CONTROLLERS",
    "ENTRY_POINT_GROUP",
    "OBSERVERS",
    "PAPER_CONTROLLERS",
    "check_controller",
    "controller_class",
    "controller_names",
    "load_entry_points",
    "load_file",
    "register_controller",
    "register_observer",
]
