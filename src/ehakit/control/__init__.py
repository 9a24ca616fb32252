"""Controllers: ESMOBC and the paper's baselines, registered like any plug-in."""

from __future__ import annotations

from ehakit.control.base import GAIN_UNITS, Controller, ControllerState
from ehakit.control.esmobc import ESMOBC
from ehakit.control.interface import PluginError
from ehakit.control.pid import PID, PIDVFF
from ehakit.control.python import PythonController
from ehakit.control.registry import (
    CONTROLLERS,
    OBSERVERS,
    PAPER_CONTROLLERS,
    controller_class,
    controller_names,
    register_controller,
    register_observer,
)
from ehakit.control.stw import STW
from ehakit.observers.base import NoObserver, Observer
from ehakit.observers.esmo import ESMO

for _ctrl in (ESMOBC, PID, PIDVFF, STW):
    register_controller(_ctrl)
for _obs in (ESMO, NoObserver):
    register_observer(_obs)


def make_controller(name: str, **settings) -> Controller:
    """Build a registered controller by name with its default settings, overridden by
    ``settings``. ``name`` may also be ``path/to/file.py:ClassName``.

    ``settings`` may use dotted keys for the observer and model: ``{"observer.eta": 3}``.
    """
    cls = controller_class(name)
    return cls().with_overrides(settings) if settings else cls()


__all__ = [
    "CONTROLLERS",
    "ESMOBC",
    "GAIN_UNITS",
    "OBSERVERS",
    "PAPER_CONTROLLERS",
    "PID",
    "PIDVFF",
    "STW",
    "Controller",
    "ControllerState",
    "Observer",
    "PluginError",
    "PythonController",
    "controller_class",
    "controller_names",
    "make_controller",
    "register_controller",
    "register_observer",
]
