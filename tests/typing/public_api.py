"""Uses of the public API as a user writes them, checked by mypy (``make test``; never run).

mypy reads this file with the package's own annotations (``py.typed``): a public name that
disappears, or whose signature or return type changes incompatibly, fails the check.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import pandas as pd

import ehakit as ek
from ehakit.params import Gain, around


def single_run() -> float:
    rig: ek.Rig = ek.load_rig()
    ctrl: ek.Controller = ek.make_controller("esmobc", k1=90.0, **{"observer.eps": 6e-3})
    run: ek.RunResult = ek.simulate(ctrl, "fast-light", rig, seed=1)
    indexes: dict[str, float] = run.metrics()
    angle: np.ndarray = run["theta"]
    assert angle.ndim == 1
    return indexes["Me_deg"]


def batch() -> pd.DataFrame:
    scenario: ek.Scenario = ek.load_scenario("fast-light")
    runs = [ek.RunSpec(ek.make_controller(name), scenario, ek.load_rig()) for name in ("pid",)]
    result: ek.BatchResult = ek.simulate_batch(runs, workers=1, keep_logs=False)
    logs: list[np.ndarray] | None = result.logs
    assert logs is None
    return result.table


def p_step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    return settings[1] * (r - y)


@dataclass(frozen=True)
class PGain(ek.Controller):
    """A proportional law (a plug-in)."""

    name: ClassVar[str] = "p-gain"
    step = staticmethod(p_step)
    observer: ek.Observer | None = None
    Kp: float = ek.spec(2.25e3, 0, 1e7, "1/s", "angle gain")

    @classmethod
    def search_space(cls) -> tuple[Gain, ...]:
        return (around("Kp", 2.25e3, 1, "1/s", "a decade either side"),)


def plug_in() -> None:
    ek.register_controller(PGain)
    names: list[str] = ek.scenario_names()
    assert "fast-light" in names
    assert isinstance(ek.__version__, str)
