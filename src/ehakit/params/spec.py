"""Declared, validated parameter fields.

Every physical parameter in ehakit is a dataclass field made with :func:`spec`, which
records its unit, its allowed range and the reason for its default. Validation and the
documentation tables are both generated from that one declaration.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from _typeshed import DataclassInstance

T = TypeVar("T", bound="DataclassInstance")


class ParameterError(ValueError):
    """A parameter value, name or file is invalid. The message names the field."""


def spec(
    default: float,
    lo: float,
    hi: float,
    unit: str,
    doc: str,
    *,
    lo_open: bool = False,
    integer: bool = False,
) -> Any:
    """Declare a validated numeric field.

    Parameters
    ----------
    default : float
        Default value, in SI units (or the unit given).
    lo, hi : float
        Allowed closed range ``[lo, hi]``; ``lo_open`` makes the lower bound exclusive.
    unit : str
        Unit shown in messages and docs.
    doc : str
        What the field is and why its default was chosen.
    integer : bool
        The value must be a whole number.
    """
    meta = {"lo": lo, "hi": hi, "unit": unit, "doc": doc, "lo_open": lo_open, "integer": integer}
    return dataclasses.field(default=default, metadata=meta)


def _describe_range(meta: Mapping) -> str:
    left = "(" if meta["lo_open"] else "["
    return f"{left}{meta['lo']:g}, {meta['hi']:g}] {meta['unit']}".rstrip()


def validate(obj: Any, prefix: str = "") -> None:
    """Check every declared field of a parameter dataclass; raise :class:`ParameterError`."""
    for f in dataclasses.fields(obj):
        meta = f.metadata
        if "lo" not in meta:
            continue
        value = getattr(obj, f.name)
        name = f"{prefix}{f.name}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(
                f"{name} must be a number in {_describe_range(meta)}, got {value!r}"
            )
        if not math.isfinite(value) and not (value == math.inf and meta["hi"] == math.inf):
            raise ParameterError(
                f"{name} = {value!r} is not finite; allowed {_describe_range(meta)}"
            )
        too_low = value <= meta["lo"] if meta["lo_open"] else value < meta["lo"]
        if too_low or value > meta["hi"]:
            raise ParameterError(
                f"{name} = {value:g} is out of range; allowed {_describe_range(meta)}"
            )
        if meta["integer"] and value != int(value):
            raise ParameterError(f"{name} = {value!r} must be a whole number")


def replace_checked(obj: T, prefix: str = "", **changes: Any) -> T:
    """``dataclasses.replace`` that rejects unknown names with the list of known ones."""
    known = {f.name for f in dataclasses.fields(obj)}
    unknown = sorted(set(changes) - known)
    if unknown:
        raise ParameterError(
            f"unknown parameter {prefix}{unknown[0]}; known: {', '.join(sorted(known))}"
        )
    return dataclasses.replace(obj, **changes)


def coerce(value: str) -> Any:
    """Turn a ``--set`` text value into a number, bool or string."""
    text = value.strip()
    lowered = text.lower()
    if lowered in ("true", "false"):
        return lowered == "true"
    try:
        number = float(text)
    except ValueError:
        return text
    return int(number) if number.is_integer() and "." not in text and "e" not in lowered else number


def read_text(path: str | Path, what: str = "file") -> str:
    """The UTF-8 text of a user's file; every failure is a :class:`ParameterError` naming it.

    ``what`` names the file's role in the message ("rig file", "study spec", ...).
    """
    p = Path(path)
    if p.is_dir():
        raise ParameterError(f"{what} {p} is a directory, not a file")
    if not p.exists():
        raise ParameterError(f"{what} {p}: no such file")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise ParameterError(f"{what} {p}: cannot read it ({exc.strerror or exc})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParameterError(
            f"{what} {p} is not UTF-8 text (byte {exc.start} is 0x{data[exc.start]:02x})"
        ) from None


def read_toml(path: str | Path, what: str = "file") -> dict:
    """Read a TOML file, turning every failure into a :class:`ParameterError` naming it."""
    p = Path(path)
    text = read_text(p, what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{what} {p}: invalid TOML: {exc}") from None


def field_table(cls: type) -> list[dict]:
    """Rows ``{name, default, unit, range, doc}`` for documentation and ``ehakit list``."""
    rows = []
    for f in dataclasses.fields(cls):
        if "lo" in f.metadata:
            rows.append(
                {
                    "name": f.name,
                    "default": f.default,
                    "unit": f.metadata["unit"],
                    "range": _describe_range(f.metadata),
                    "doc": f.metadata["doc"],
                }
            )
    return rows
