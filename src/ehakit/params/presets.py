"""Named rig presets shipped as TOML files in ``ehakit/presets``."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from ehakit.params.rig import Rig
from ehakit.params.spec import ParameterError, read_toml

DEFAULT_RIG = "table1-low-leak"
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


def rig_file_data(name_or_path: str | Path = DEFAULT_RIG) -> tuple[dict, str]:
    """The raw TOML data of a preset (by name or alias) or a rig file, and where it came
    from (``"preset NAME"`` / ``"rig file PATH"``): for tables a :class:`Rig` does not keep,
    such as ``[readings]`` (:func:`ehakit.evidence.readings_of`)."""
    text = str(name_or_path)
    if text in ALIASES and not Path(text).exists():
        text = ALIASES[text]
    candidate = _preset_dir() / f"{text}.toml"
    if candidate.is_file():
        return read_toml(candidate, "rig preset"), f"preset {text}"
    return read_toml(Path(text), "rig file"), f"rig file {text}"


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
