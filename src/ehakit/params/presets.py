"""Named rig presets shipped as TOML files in ``ehakit/presets``."""

from __future__ import annotations

from collections.abc import Mapping
from importlib import resources
from pathlib import Path
from typing import Any

from ehakit.params.rig import Rig
from ehakit.params.spec import ParameterError, read_toml

DEFAULT_RIG = "paper-evidence"
#: Names that stand for another preset. ``default-rig`` always means the current default;
#: the rig it named until issue 15 (Table 1 + air + friction) is now ``air-friction-rig``.
ALIASES = {"default-rig": DEFAULT_RIG}


def _preset_dir() -> Path:
    return Path(str(resources.files("ehakit") / "presets"))


def preset_names() -> list[str]:
    """Names of the shipped rig presets."""
    return sorted(p.stem for p in _preset_dir().glob("*.toml"))


PRESETS = tuple(preset_names())
"""Names of the shipped rig presets (``ehakit list`` shows them with their descriptions)."""


def load_rig(name_or_path: str | Path = DEFAULT_RIG) -> Rig:
    """Load a preset by name (``table1-low-leak``, ``table1``, ...) or a rig TOML file by path."""
    text = str(name_or_path)
    if text in ALIASES and not Path(text).exists():
        text = ALIASES[text]
    candidate = _preset_dir() / f"{text}.toml"
    if candidate.is_file():
        data = read_toml(candidate, "rig preset")
        base = load_rig(data["base"]) if data.get("base") not in (None, text) else None
        return Rig.from_dict(data, name=text, source=f"preset {text}", base=base)
    path = Path(text)
    if path.suffix == ".toml" or path.exists():
        return load_rig_file(path)
    raise ParameterError(
        f"unknown rig {text!r}: not a preset ({', '.join(preset_names())}) and not a file"
    )


def readings_of(data: Mapping[str, Any], source: str = "") -> dict[str, str]:
    """The ``[readings]`` table of a rig file's data: ``{controller: gain_units}``.

    Rig presets written from a calibration record the gain reading that goes with the rig
    (``[readings] pid = "deg-rpm"``); a rig without one gives ``{}``.
    """
    table = data.get("readings", {})
    if not isinstance(table, Mapping) or not all(isinstance(v, str) for v in table.values()):
        where = f"{source}: " if source else ""
        raise ParameterError(f"{where}[readings] must map controller names to gain_units strings")
    return dict(table)


def load_readings(name_or_path: str | Path = DEFAULT_RIG) -> dict[str, str]:
    """The ``[readings]`` of a preset or rig file: ``{controller: gain_units}`` that go with
    the rig (a calibrated preset records how the paper's baseline gains were read on it;
    ``ehakit.evidence``). A rig without one, or a file that inherits one from its ``base``
    preset (a rig file's default base is :data:`DEFAULT_RIG`), gives the nearest table
    found; ``{}`` if none."""
    text = str(name_or_path)
    if text in ALIASES and not Path(text).exists():
        text = ALIASES[text]
    candidate = _preset_dir() / f"{text}.toml"
    path = candidate if candidate.is_file() else Path(text)
    data = read_toml(path, "rig preset" if candidate.is_file() else "rig file")
    found = readings_of(data, str(path))
    # A rig file without ``base`` is based on the default rig (load_rig_file): so are its
    # readings.
    base = data.get("base", None if candidate.is_file() else DEFAULT_RIG)
    if not found and isinstance(base, str) and base != text and base in (*preset_names(), *ALIASES):
        return load_readings(base)
    return found


def load_rig_file(path: str | Path) -> Rig:
    """Load a user's rig TOML: ``base`` (a preset name, default :data:`DEFAULT_RIG`) plus
    changes.

    The file may give ``base = "table1"`` (or any preset of :func:`preset_names`), then only
    the values that differ from it in ``[plant]``, ``[sensor]`` and ``[timing]``. An empty
    file is refused (it would silently mean the base rig); every error names the file.
    """
    p = Path(path)
    data = read_toml(p, "rig file")
    if not data:
        raise ParameterError(
            f'rig file {p} is empty; give at least base = "{DEFAULT_RIG}" or a [plant] table'
        )
    base_name = data.get("base", DEFAULT_RIG)
    if not isinstance(base_name, str) or base_name not in (*preset_names(), *ALIASES):
        raise ParameterError(
            f"rig file {p}: base = {base_name!r} is not a preset; allowed: "
            f"{', '.join([*preset_names(), *ALIASES])}"
        )
    base = load_rig(base_name)
    if "description" not in data:
        data = {**data, "description": f"{base_name} with the changes in {p.name}"}
    return Rig.from_dict(data, name=p.stem, source=f"rig file {p}", base=base)
