"""Controllers: ESMOBC and the paper's baselines, in one registry."""

from __future__ import annotations

from ehakit.control.base import GAIN_UNITS, Controller, ControllerState
from ehakit.control.esmobc import ESMOBC
from ehakit.control.pid import PID, PIDVFF
from ehakit.control.stw import STW
from ehakit.params.spec import ParameterError

CONTROLLERS: dict[str, type[Controller]] = {c.name: c for c in (ESMOBC, PID, PIDVFF, STW)}


def make_controller(name: str, **settings) -> Controller:
    """Build a registered controller by name with the paper's gains, overridden by ``settings``.

    ``settings`` may use dotted keys for the observer and model: ``{"observer.eta": 3}``.
    """
    try:
        cls = CONTROLLERS[name.lower()]
    except KeyError:
        raise ParameterError(
            f"unknown controller {name!r}; known: {', '.join(CONTROLLERS)}"
        ) from None
    return cls().with_overrides(settings) if settings else cls()


__all__ = [
    "CONTROLLERS",
    "ESMOBC",
    "GAIN_UNITS",
    "PID",
    "PIDVFF",
    "STW",
    "Controller",
    "ControllerState",
    "make_controller",
]
