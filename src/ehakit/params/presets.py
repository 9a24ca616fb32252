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


def load_rig(name_or_path: str | Path = DEFAULT_RIG) -> Rig:
    """Load a preset by name (``table1-low-leak``, ``table1``, ...) or a rig TOML file by path."""
    text = str(name_or_path)
    if text in ALIASES and not Path(text).exists():
        text = ALIASES[text]
    candidate = _preset_dir() / f"{text}.toml"
    if candidate.is_file():
        return Rig.from_dict(read_toml(candidate), name=text, source=f"preset {text}")
    path = Path(text)
    if path.suffix == ".toml" or path.exists():
        return Rig.from_toml(path)
    raise ParameterError(
        f"unknown rig {text!r}: not a preset ({', '.join(preset_names())}) and not a file"
    )
