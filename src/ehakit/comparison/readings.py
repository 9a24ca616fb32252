"""Gain readings applied to a set of controllers (a rig's own reading is
:func:`ehakit.params.presets.load_readings`)."""

from __future__ import annotations

from collections.abc import Mapping

from ehakit.control.base import Controller
from ehakit.evidence.ensemble import apply_readings


def with_readings(
    controllers: Mapping[str, Controller], readings: Mapping[str, str], fixed=frozenset()
) -> dict[str, Controller]:
    """``controllers`` with ``readings`` applied, except those named in ``fixed`` (the
    user's --gains win over a reading)."""
    return {
        name: ctrl if name in fixed else apply_readings(ctrl, readings)
        for name, ctrl in controllers.items()
    }


__all__ = ["with_readings"]
