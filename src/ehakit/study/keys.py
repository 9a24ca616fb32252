"""Dotted parameter keys of a study and the object each one changes.

=============================  ==========================================================
key                            changes
=============================  ==========================================================
``plant.NAME``                 the truth rig's plant (``Rig.with_overrides``)
``sensor.NAME``                the encoder: ``sensor.noise_std`` [rad],
                               ``sensor.counts_per_rev`` [1/rev], ``sensor.delay_samples``
``timing.NAME``                ``timing.sample_time`` [s], ``timing.substeps``
``scenario.NAME``              every scenario: ``scenario.load_mass`` [kg] (the load),
                               ``scenario.duration``, ``scenario.reference.amplitude_deg``
``controller.NAME``            every controller of the study (``k1``, ``observer.omega``,
                               ``model.Ct``, ...); each must have the field
``controller.CTRL.NAME``       only controller ``CTRL`` (e.g. ``controller.pid.Kp``)
=============================  ==========================================================

Only declared numeric fields can be studied. ``plant.mass`` is rejected because every
scenario replaces it with its ``load_mass``: sample ``scenario.load_mass`` instead.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from ehakit.control import CONTROLLERS, Controller
from ehakit.params.rig import SECTIONS, Rig
from ehakit.params.spec import ParameterError
from ehakit.scenario import Scenario

RIG, SCENARIO, CONTROLLER = "rig", "scenario", "controller"


@dataclass(frozen=True)
class ParamKey:
    """A parsed key: ``text`` as written, the ``target`` it changes, the ``field`` path
    inside that target (as its ``with_overrides`` takes it) and, for controller-specific
    keys, the one ``controller`` name it applies to."""

    text: str
    target: str
    field: str
    controller: str | None = None

    def applies_to(self, controller: str) -> bool:
        """Whether this key changes runs of ``controller``."""
        return self.controller is None or self.controller == controller

    def override_key(self) -> str:
        """The key for the target's ``with_overrides``."""
        return self.text if self.target == RIG else self.field


def _resolve(obj: Any, path: list[str], shown: str) -> tuple[Any, dataclasses.Field]:
    """Walk ``path`` through nested dataclasses; return (owner, field) of the leaf."""
    owner = obj
    for i, name in enumerate(path):
        fields = {f.name: f for f in dataclasses.fields(owner)}
        if name not in fields:
            known = sorted(n for n, f in fields.items() if "lo" in f.metadata or _nested(owner, n))
            raise ParameterError(f"unknown parameter {shown!r}; known here: {', '.join(known)}")
        if i == len(path) - 1:
            return owner, fields[name]
        owner = getattr(owner, name)
        if not dataclasses.is_dataclass(owner):
            raise ParameterError(f"unknown parameter {shown!r}: {name!r} has no fields")
    raise ParameterError(f"parameter {shown!r} names no field")  # pragma: no cover


def _nested(owner: Any, name: str) -> bool:
    return dataclasses.is_dataclass(getattr(owner, name, None))


def parse_key(
    text: str, rig: Rig, scenarios: list[Scenario], controllers: list[Controller]
) -> ParamKey:
    """Parse and check ``text`` against the study's rig, scenarios and controllers.

    Raises :class:`ParameterError` naming the key for an unknown namespace or field, a
    non-numeric field, or a controller-specific key for a controller not in the study.
    """
    head, _, rest = text.partition(".")
    if not rest:
        raise ParameterError(
            f"parameter {text!r} needs a namespace: plant., sensor., timing., scenario. "
            "or controller."
        )
    if head in SECTIONS:
        if text == "plant.mass":
            raise ParameterError(
                "plant.mass is replaced by each scenario's load; use scenario.load_mass"
            )
        key = ParamKey(text, RIG, text)
        _check_numeric(key, rig)
        return key
    if head == "scenario":
        key = ParamKey(text, SCENARIO, rest)
        for scen in scenarios:
            _check_numeric(key, scen)
        return key
    if head == "controller":
        first, _, inner = rest.partition(".")
        names = [c.name for c in controllers]
        if first in CONTROLLERS and inner:
            if first not in names:
                raise ParameterError(
                    f"parameter {text!r} is for controller {first!r}, which the study does "
                    f"not run (controllers: {', '.join(names)})"
                )
            key = ParamKey(text, CONTROLLER, inner, controller=first)
            _check_numeric(key, next(c for c in controllers if c.name == first))
            return key
        key = ParamKey(text, CONTROLLER, rest)
        for ctrl in controllers:
            try:
                _check_numeric(key, ctrl)
            except ParameterError as exc:
                raise ParameterError(
                    f"{exc} (controller {ctrl.name}; use controller.NAME.FIELD for a key "
                    "that only some controllers have)"
                ) from None
        return key
    raise ParameterError(
        f"unknown parameter namespace {head!r} in {text!r}; use plant., sensor., timing., "
        "scenario. or controller."
    )


def _check_numeric(key: ParamKey, obj: Any) -> None:
    path = key.text.split(".") if key.target == RIG else key.field.split(".")
    _, field = _resolve(obj, path, key.text)
    if "lo" not in field.metadata:
        raise ParameterError(f"parameter {key.text!r} is not a numeric parameter")


def field_meta(key: ParamKey, obj: Any) -> dict:
    """The declaration (range, unit, integer flag) of ``key``'s field on ``obj``."""
    path = key.text.split(".") if key.target == RIG else key.field.split(".")
    return dict(_resolve(obj, path, key.text)[1].metadata)


def nominal(key: ParamKey, obj: Any) -> float:
    """The value of ``key`` on the unsampled rig, scenario or controller ``obj``."""
    path = key.text.split(".") if key.target == RIG else key.field.split(".")
    value = obj
    for name in path:
        value = getattr(value, name)
    return float(value)


def base_object(key: ParamKey, rig: Rig, scenario: Scenario, controller: Controller) -> Any:
    """Which of the three objects ``key`` reads its nominal value from."""
    return {RIG: rig, SCENARIO: scenario, CONTROLLER: controller}[key.target]


def apply(
    values: dict[ParamKey, float], rig: Rig, scenario: Scenario, controller: Controller
) -> tuple[Rig, Scenario, Controller]:
    """The three objects with ``values`` applied (each validated by its own class)."""
    groups: dict[str, dict[str, Any]] = {RIG: {}, SCENARIO: {}, CONTROLLER: {}}
    for key, value in values.items():
        if key.applies_to(controller.name):
            groups[key.target][key.override_key()] = value
    if groups[RIG]:
        rig = rig.with_overrides(groups[RIG])
    if groups[SCENARIO]:
        scenario = scenario.with_overrides(groups[SCENARIO])
    if groups[CONTROLLER]:
        controller = controller.with_overrides(groups[CONTROLLER])
    return rig, scenario, controller
