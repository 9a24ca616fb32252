"""``--set KEY=VALUE`` overrides: parsing, sorting by target, validation, application.

Used by every command that takes ``--set`` (simulate, analyze, ...).
"""

from __future__ import annotations

import dataclasses
from typing import Any

from ehakit.cli_common import CliError

# ---------------------------------------------------------------------------------------

RIG_SECTIONS = ("plant", "sensor", "timing")
SET_HELP = (
    "Override one parameter, KEY=VALUE; repeatable. Keys: plant.NAME, sensor.NAME, "
    "timing.NAME (the rig); controller.NAME, controller.observer.NAME, controller.model.NAME; "
    "scenario.NAME, scenario.reference.NAME. `ehakit list --params` shows them all."
)


@dataclasses.dataclass
class Settings:
    """``--set`` overrides sorted by target, with the dotted key left for each target."""

    rig: dict[str, Any] = dataclasses.field(default_factory=dict)
    controller: dict[str, Any] = dataclasses.field(default_factory=dict)
    scenario: dict[str, Any] = dataclasses.field(default_factory=dict)


def parse_settings(items: list[str] | None) -> Settings:
    """Split ``["plant.Af=12", "controller.k1=90"]`` by target; values via ``spec.coerce``."""
    from ehakit.params.spec import coerce

    out = Settings()
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not text.strip():
            raise CliError(f"malformed --set {item!r}: expected KEY=VALUE, e.g. plant.Af=12")
        head, _, rest = key.partition(".")
        if not rest:
            raise CliError(
                f"--set key {key!r} names no parameter: use plant.NAME, sensor.NAME, "
                "timing.NAME, controller.NAME or scenario.NAME"
            )
        value = coerce(text)
        if head in RIG_SECTIONS:
            if key == "plant.mass":
                raise CliError(
                    "plant.mass is replaced by the scenario's load: use scenario.load_mass"
                )
            out.rig[key] = value
        elif head == "controller":
            out.controller[rest] = value
        elif head == "scenario":
            out.scenario[rest] = value
        else:
            raise CliError(
                f"unknown --set key {key!r}: it must start with plant., sensor., timing., "
                "controller. or scenario."
            )
    return out


def check_setting(root: Any, path: str, value: Any, label: str) -> None:
    """Refuse a value that would replace a group (``controller.observer=3``) or change type.

    Unknown names are left to the library, whose message lists the known ones.
    """
    obj = root
    for part in path.split("."):
        if not dataclasses.is_dataclass(obj) or part not in {
            f.name for f in dataclasses.fields(obj)
        }:
            return
        obj = getattr(obj, part)
    if dataclasses.is_dataclass(obj) or isinstance(obj, dict):
        raise CliError(f"{label} is a group of parameters; set {label}.NAME instead")
    if isinstance(obj, bool) and not isinstance(value, bool):
        raise CliError(f"{label} must be true or false, got {value!r}")
    if isinstance(obj, str) and not isinstance(value, str):
        raise CliError(f"{label} must be text, got {value!r}")


def apply_settings(settings: Settings, rig, controller, scenario):
    """Return (rig, controller, scenario) with the overrides applied and validated."""
    for key, value in settings.rig.items():
        check_setting(rig, key, value, key)
    for key, value in settings.controller.items():
        check_setting(controller, key, value, f"controller.{key}")
    for key, value in settings.scenario.items():
        check_setting(scenario, key, value, f"scenario.{key}")
    if settings.rig:
        rig = rig.with_overrides(settings.rig)
    if settings.controller:
        controller = controller.with_overrides(settings.controller)
    if settings.scenario:
        scenario = scenario.with_overrides(settings.scenario)
    return rig, controller, scenario


