"""Named rig presets shipped as TOML files in ``ehakit/presets``."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

from ehakit.params.rig import Rig
from ehakit.params.spec import ParameterError, read_toml

DEFAULT_RIG = "table1-low-leak"
#: Presets that were renamed: old name -> new name (loading the old name says so).
RENAMED = {"default-rig": "air-friction-rig"}


def _preset_dir() -> Path:
    return Path(str(resources.files("ehakit") / "presets"))


def preset_names() -> list[str]:
    """Names of the shipped rig presets."""
    return sorted(p.stem for p in _preset_dir().glob("*.toml"))


PRESETS = tuple(preset_names())


def load_rig(name_or_path: str | Path = DEFAULT_RIG) -> Rig:
    """Load a preset by name (``table1-low-leak``, ``table1``, ...) or a rig TOML file by path."""
    text = str(name_or_path)
    if text in RENAMED and not Path(text).exists():
        raise ParameterError(
            f"rig preset {text!r} was renamed {RENAMED[text]!r}; the default rig is now "
            f"{DEFAULT_RIG!r} (docs/model.md, 'The default rig')"
        )
    candidate = _preset_dir() / f"{text}.toml"
    if candidate.is_file():
        return Rig.from_dict(read_toml(candidate), name=text, source=f"preset {text}")
    path = Path(text)
    if path.suffix == ".toml" or path.exists():
        return Rig.from_toml(path)
    raise ParameterError(
        f"unknown rig {text!r}: not a preset ({', '.join(preset_names())}) and not a file"
    )
