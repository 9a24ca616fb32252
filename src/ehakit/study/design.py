"""A validated study: what a Monte Carlo study or a sweep is, independent of how it is read.

:mod:`ehakit.study.spec` reads and checks a TOML spec into a :class:`Study`;
:mod:`ehakit.study.sampling` and :mod:`ehakit.study.runs` turn its points into runs. Every
run's inputs are a pure function of the :class:`Study` and the run's index.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from typing import Any

from ehakit import __version__, jsonio
from ehakit.control import Controller
from ehakit.params.rig import Rig
from ehakit.scenario import Scenario
from ehakit.study.distributions import Distribution
from ehakit.study.keys import ParamKey

MONTECARLO, SWEEP = "montecarlo", "sweep"
SAMPLINGS = ("random", "lhs")
SCALES = ("linear", "log")
DEFAULT_CHUNK = 100
MAX_POINTS = 10**9


@dataclass(frozen=True)
class Parameter:
    """An uncertain (or fixed) parameter: its key and distribution."""

    key: ParamKey
    dist: Distribution


@dataclass(frozen=True)
class Axis:
    """One sweep axis: a key and its grid values (strictly increasing)."""

    key: ParamKey
    values: tuple[float, ...]
    scale: str = "linear"


@dataclass(frozen=True)
class Study:
    """A validated study. Every run's inputs are a pure function of this and its index.

    A *point* is one sampled (or grid) parameter set; each point runs every controller on
    every scenario, so the study has ``n_points x len(controllers) x len(scenarios)`` runs.
    """

    kind: str
    name: str
    rig: Rig
    scenarios: tuple[Scenario, ...]
    controllers: tuple[Controller, ...]
    parameters: tuple[Parameter, ...] = ()
    axes: tuple[Axis, ...] = ()
    runs: int = 0
    seed: int = 0
    sampling: str = "random"
    chunk_size: int = DEFAULT_CHUNK
    keep_worst: int = 3
    worst_by: str = "Me_deg"
    description: str = ""
    source: str = field(default="", compare=False)

    @property
    def n_points(self) -> int:
        """Sampled rigs (Monte Carlo) or grid points (sweep)."""
        if self.kind == SWEEP:
            return math.prod(len(a.values) for a in self.axes)
        return self.runs

    @property
    def runs_per_point(self) -> int:
        """Controllers x scenarios."""
        return len(self.controllers) * len(self.scenarios)

    @property
    def n_runs(self) -> int:
        """Total simulations."""
        return self.n_points * self.runs_per_point

    @property
    def n_chunks(self) -> int:
        """Chunks of at most ``chunk_size`` points."""
        return -(-self.n_points // self.chunk_size)

    @property
    def random_parameters(self) -> tuple[Parameter, ...]:
        """Parameters that consume a random dimension, sorted by key (the LHS column order)."""
        return tuple(
            sorted((p for p in self.parameters if p.dist.random), key=lambda p: p.key.text)
        )

    @property
    def columns(self) -> tuple[str, ...]:
        """Parameter columns of the result table: sweep axes first, then ``[parameters]``."""
        return tuple(a.key.text for a in self.axes) + tuple(p.key.text for p in self.parameters)

    def to_dict(self) -> dict:
        """Fully resolved plain-data form (rig, scenarios and controllers expanded)."""
        return json_safe(
            {
                "kind": self.kind,
                "name": self.name,
                "description": self.description,
                "rig": self.rig.to_dict(),
                "scenarios": [dataclasses.asdict(s) for s in self.scenarios],
                "controllers": [c.to_dict() for c in self.controllers],
                "parameters": {p.key.text: p.dist.to_dict() for p in self.parameters},
                "axes": [
                    {"key": a.key.text, "values": list(a.values), "scale": a.scale}
                    for a in self.axes
                ],
                "runs": self.runs,
                "seed": self.seed,
                "sampling": self.sampling,
                "chunk_size": self.chunk_size,
                "keep_worst": self.keep_worst,
                "worst_by": self.worst_by,
            }
        )

    def fingerprint(self) -> str:
        """SHA-256 of :meth:`to_dict` and the ehakit version: what a resume must match."""
        text = json.dumps({"study": self.to_dict(), "version": __version__}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


def json_safe(obj: Any) -> Any:
    """JSON-safe copy under ehakit's one convention (:func:`ehakit.jsonio.to_data`)."""
    return jsonio.to_data(obj)


__all__ = [
    "DEFAULT_CHUNK",
    "MAX_POINTS",
    "MONTECARLO",
    "SAMPLINGS",
    "SCALES",
    "SWEEP",
    "Axis",
    "Parameter",
    "Study",
    "json_safe",
]
