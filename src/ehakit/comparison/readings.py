"""The gain reading that goes with a rig: its file's ``[readings]`` table, or its base's."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from ehakit.control.base import Controller
from ehakit.evidence.ensemble import apply_readings, readings_of
from ehakit.params.presets import rig_file_data


def rig_readings(name_or_path: str | Path) -> dict[str, str]:
    """``{controller: gain_units}`` of a preset or rig file: its own ``[readings]`` table,
    else that of the preset it is based on (``base``), else ``{}``."""
    seen = set()
    current: str | Path | None = name_or_path
    while current is not None and str(current) not in seen:
        seen.add(str(current))
        data, source = rig_file_data(current)
        readings = readings_of(data, source)
        if readings:
            return readings
        current = data.get("base")
        if current is None and source.startswith("rig file"):
            from ehakit.params.presets import DEFAULT_RIG

            current = DEFAULT_RIG  # a rig file without base is based on the default rig
    return {}


def with_readings(
    controllers: Mapping[str, Controller], readings: Mapping[str, str], fixed=frozenset()
) -> dict[str, Controller]:
    """``controllers`` with ``readings`` applied, except those named in ``fixed`` (the
    user's --gains win over a reading)."""
    return {
        name: ctrl if name in fixed else apply_readings(ctrl, readings)
        for name, ctrl in controllers.items()
    }


__all__ = ["rig_readings", "with_readings"]
