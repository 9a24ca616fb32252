"""The paper's experiments as data: ``ehakit/scenarios/*.toml``."""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from ehakit.params.spec import ParameterError, read_toml, replace_checked, spec, validate
from ehakit.reference import REFERENCE_KINDS, Reference, Sine

ZERO_TIME = np.zeros(1)


@dataclass(frozen=True)
class Scenario:
    """A reference, a load and a run length, with the window the indexes are taken over."""

    name: str = "custom"
    description: str = ""
    reference: Reference = field(default_factory=Sine)
    load_mass: float = spec(1.0, 0, 1e3, "kg", "hanging load")
    duration: float = spec(40.0, 0, 1e5, "s", "simulated time", lo_open=True)
    eval_window: float = spec(20.0, 0, 1e5, "s", "trailing window of the indexes", lo_open=True)
    paper_table: int = 0
    paper: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        validate(self, "scenario.")
        if self.eval_window > self.duration:
            raise ParameterError(
                f"scenario.eval_window = {self.eval_window:g} s exceeds "
                f"scenario.duration = {self.duration:g} s"
            )

    @classmethod
    def from_dict(cls, data: dict, source: str = "") -> Scenario:
        """Build from the TOML layout; unknown keys are errors naming the key."""
        data = dict(data)
        ref = data.pop("reference", {})
        if not isinstance(ref, dict):
            raise ParameterError(f"{source}: [reference] must be a table")
        ref = dict(ref)
        kind = ref.pop("kind", "sine")
        if kind not in REFERENCE_KINDS:
            where = f"{source}: " if source else ""
            raise ParameterError(
                f"{where}scenario.reference.kind = {kind!r} is unknown; known: "
                f"{', '.join(REFERENCE_KINDS)}"
            )
        try:
            reference = replace_checked(REFERENCE_KINDS[kind](), "scenario.reference.", **ref)
            return replace_checked(cls(), "scenario.", reference=reference, **data)
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc}" if source else str(exc)) from None

    def with_overrides(self, overrides: dict) -> Scenario:
        """Copy with ``{"duration": 10, "reference.amplitude_deg": 20}`` applied."""
        ref = {k.split(".", 1)[1]: v for k, v in overrides.items() if k.startswith("reference.")}
        own = {k: v for k, v in overrides.items() if not k.startswith("reference.")}
        if ref:
            own["reference"] = replace_checked(self.reference, "scenario.reference.", **ref)
        return replace_checked(self, "scenario.", **own)

    def n_steps(self, sample_time: float) -> int:
        """Number of controller samples in the run."""
        return round(self.duration / sample_time)

    def eval_start(self, sample_time: float) -> int:
        """Index of the first sample inside the evaluation window."""
        return self.n_steps(sample_time) - round(self.eval_window / sample_time)

    @property
    def start_angle(self) -> float:
        """Reference angle at t = 0 [rad]: the rig starts at rest there."""
        # At a one-sample time array: the compiled reference evaluation every caller of a
        # run uses (a 0-d time would load a second specialisation at start-up).
        return float(self.reference(ZERO_TIME)[0][0])


def _scenario_dir() -> Path:
    return Path(str(resources.files("ehakit") / "scenarios"))


def scenario_names() -> list[str]:
    """Names of the shipped scenarios, in the paper's order."""
    paths = sorted(_scenario_dir().glob("*.toml"))
    return [p.stem for p in sorted(paths, key=lambda p: read_toml(p).get("paper_table", 99))]


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load a shipped scenario by name (``slow-light``) or a scenario TOML by path."""
    text = str(name_or_path)
    path = _scenario_dir() / f"{text}.toml"
    if not path.is_file():
        path = Path(text)
        if not (path.suffix == ".toml" or path.exists()):
            raise ParameterError(f"unknown scenario {text!r}; known: {', '.join(scenario_names())}")
        data = read_toml(path, "scenario file")
        if not data:  # it would silently mean the default scenario
            raise ParameterError(
                f"scenario file {path} is empty; give at least duration, eval_window and a "
                "[reference] table (ehakit excite writes one)"
            )
        return Scenario.from_dict(data, source=str(path))
    return Scenario.from_dict(read_toml(path), source=str(path.name))
