"""The one JSON writer (and reader) of every file and ``--json`` output ehakit produces.

Convention (docs/reliability.md): output is standard JSON (``allow_nan=False``); a NaN
(a missing or undefined number) is written as ``null``; +/-infinity (a real value, e.g. an
infinite gain margin or an unbounded range) as the strings ``"inf"`` and ``"-inf"``;
numpy scalars and arrays become plain numbers and lists; tuples become lists.
:func:`loads` / :func:`read_json` turn ``"inf"`` / ``"-inf"`` back into floats.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

INF_TEXT = {math.inf: "inf", -math.inf: "-inf"}


def to_data(obj: Any) -> Any:
    """Plain JSON data under the convention above (recursively)."""
    if isinstance(obj, Mapping):
        return {str(k): to_data(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_data(v) for v in obj]
    if hasattr(obj, "tolist") and hasattr(obj, "dtype"):  # numpy scalar or array
        return to_data(obj.tolist())
    if isinstance(obj, float):
        if math.isnan(obj):
            return None
        if math.isinf(obj):
            return INF_TEXT[obj]
    return obj


def dumps(obj: Any, indent: int | None = 2, sort_keys: bool = False) -> str:
    """JSON text of ``obj`` (a trailing newline when indented)."""
    text = json.dumps(to_data(obj), indent=indent, allow_nan=False, sort_keys=sort_keys)
    return text + "\n" if indent is not None else text


def write_json(path: str | Path, obj: Any, indent: int | None = 2) -> Path:
    """Write ``obj`` to ``path`` atomically (temporary file, then rename; recorded by the
    open output folder it lies in, :func:`ehakit.outdir.atomic_path`); returns the path."""
    from ehakit.outdir import write_text

    return write_text(path, dumps(obj, indent))


def _restore(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _restore(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_restore(v) for v in obj]
    if obj == "inf":
        return math.inf
    if obj == "-inf":
        return -math.inf
    return obj


def loads(text: str) -> Any:
    """Parse JSON written by :func:`dumps`, with ``"inf"`` / ``"-inf"`` back as floats."""
    return _restore(json.loads(text))


def read_json(path: str | Path) -> Any:
    """:func:`loads` of a file."""
    return loads(Path(path).read_text())


__all__ = ["dumps", "loads", "read_json", "to_data", "write_json"]
