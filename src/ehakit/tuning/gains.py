"""Gain files: tuned controller settings as TOML, written by ``ehakit tune`` and read by
``ehakit simulate --gains`` / ``ehakit reproduce --gains``.

Layout (one file may hold several controllers)::

    [meta]                          # provenance, ignored by the loader
    tool = "ehakit tune"
    rig = "air-friction-rig"

    [controllers.esmobc]            # the controller's own settings
    k1 = 123.4
    T1 = 0.0085

    [controllers.esmobc.observer]   # its ESMO
    omega = 150.0

    [controllers.esmobc.model]      # its design model, only where it differs from Table 1

Every value is applied on top of the controller's defaults (the paper's gains) with
:meth:`Controller.with_overrides`, so unknown keys fail with the list of known ones, and a
file that names only some settings keeps the paper's values for the rest. Floats are
written with ``repr`` (the shortest text that reads back to the same double), so a written
controller loads back bit for bit.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ehakit.control import Controller, controller_names, make_controller
from ehakit.params.rig import ModelParams
from ehakit.params.spec import ParameterError, read_toml

NESTED = ("observer", "model")


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            raise ValueError("a gain file cannot hold NaN")
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        text = repr(value)
        return text if any(c in text for c in ".eE") else text + ".0"
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"cannot write {type(value).__name__} {value!r} to a gain file")


def _table(lines: list[str], header: str, items: Mapping[str, Any]) -> None:
    lines.append(f"[{header}]")
    for key, value in items.items():
        lines.append(f"{key} = {_toml_value(value)}")
    lines.append("")


def controller_tables(controller: Controller) -> dict[str, dict[str, Any]]:
    """The settings of ``controller`` as {"": own, "observer": ..., "model": ...}; the model
    only if it differs from the design model's defaults (Table 1)."""
    own: dict[str, Any] = {}
    nested: dict[str, dict[str, Any]] = {}
    for f in dataclasses.fields(controller):
        value = getattr(controller, f.name)
        if f.name in NESTED:
            if value is None:  # e.g. a controller without an observer: nothing to write
                continue
            nested[f.name] = {g.name: getattr(value, g.name) for g in dataclasses.fields(value)}
        else:
            own[f.name] = value
    if controller.model == ModelParams():
        nested.pop("model", None)
    return {"": own, **nested}


def gains_toml(controllers: Iterable[Controller], meta: Mapping[str, Any] | None = None) -> str:
    """TOML text for ``controllers`` with an optional ``[meta]`` table of scalars."""
    lines = [
        "# Controller settings written by `ehakit tune`.",
        "# Use with `ehakit simulate --gains FILE`, `ehakit reproduce --gains FILE` or",
        "# ehakit.tuning.load_gains(FILE); unnamed settings keep the paper's values.",
        "",
    ]
    if meta:
        _table(lines, "meta", {k: v for k, v in meta.items() if v is not None})
    for ctrl in controllers:
        for part, items in controller_tables(ctrl).items():
            header = f"controllers.{ctrl.name}" + (f".{part}" if part else "")
            _table(lines, header, items)
    return "\n".join(lines)


def write_gains(
    path: str | Path,
    controllers: Controller | Iterable[Controller],
    meta: Mapping[str, Any] | None = None,
    force: bool = False,
) -> Path:
    """Write a gain file; refuses to replace an existing file unless ``force``."""
    p = Path(path)
    if p.exists() and not force:
        raise FileExistsError(f"{p} exists; use --force to overwrite it")
    if isinstance(controllers, Controller):
        controllers = [controllers]
    from ehakit.outdir import write_text

    return write_text(p, gains_toml(controllers, meta))


def controllers_from_dict(data: Mapping[str, Any], source: str = "") -> dict[str, Controller]:
    """Controllers from the parsed TOML layout of the module docstring."""
    where = f"{source}: " if source else ""
    unknown = sorted(set(data) - {"meta", "controllers"})
    if unknown:
        raise ParameterError(f"{where}unknown table [{unknown[0]}]; expected [controllers.NAME]")
    tables = data.get("controllers", {})
    if not isinstance(tables, dict) or not tables:
        raise ParameterError(f"{where}no [controllers.NAME] table")
    out: dict[str, Controller] = {}
    for name, items in tables.items():
        if name.lower() not in controller_names():
            raise ParameterError(
                f"{where}unknown controller [controllers.{name}]; "
                f"known: {', '.join(controller_names())}"
            )
        if not isinstance(items, dict):
            raise ParameterError(f"{where}[controllers.{name}] must be a table")
        overrides: dict[str, Any] = {}
        for key, value in items.items():
            if isinstance(value, dict):
                if key not in NESTED:
                    raise ParameterError(
                        f"{where}unknown table [controllers.{name}.{key}]; known: observer, model"
                    )
                overrides.update({f"{key}.{k}": v for k, v in value.items()})
            elif key != "name":
                overrides[key] = value
        try:
            out[name.lower()] = make_controller(name, **overrides)
        except ParameterError as exc:
            raise ParameterError(f"{where}[controllers.{name}]: {exc}") from None
    return out


def load_gains(*paths: str | Path) -> dict[str, Controller]:
    """Controllers from one or more gain files, ``{name: Controller}``; later files win.

    For the CLI: ``ctrl = gains.get(name) or make_controller(name)``, then ``--set`` on top.
    """
    out: dict[str, Controller] = {}
    for path in paths:
        p = Path(path)
        out.update(controllers_from_dict(read_toml(p, "gain file"), source=str(p)))
    return out


def controller_from_gains(name: str, *paths: str | Path) -> Controller:
    """Controller ``name`` from gain files (later files win); raise :class:`ParameterError`
    if none of them holds it. For ``ehakit simulate --gains FILE``."""
    if ".py:" in name:  # a plug-in file: register it, then look for its registry name
        from ehakit.control import controller_class

        name = controller_class(name).name
    found = load_gains(*paths)
    key = name.lower()
    if key not in found:
        where = ", ".join(str(p) for p in paths)
        held = ", ".join(found) or "none"
        raise ParameterError(f"{where}: no [controllers.{key}] table (holds: {held})")
    return found[key]


def gains_meta(path: str | Path) -> dict[str, Any]:
    """The ``[meta]`` table of a gain file (empty if none)."""
    return dict(read_toml(Path(path)).get("meta", {}))


__all__ = [
    "controller_from_gains",
    "controllers_from_dict",
    "gains_meta",
    "gains_toml",
    "load_gains",
    "write_gains",
]
