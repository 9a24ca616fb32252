"""What an episode is made of: the packed rig, scenario, start state and noise, and the
plant randomisation of seeded resets.

Every array comes from :func:`ehakit.sim.run.prepare`, the function :func:`ehakit.simulate`
packs its runs with, so an episode on a given plant is the run ``simulate`` would make.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ehakit.control import make_controller
from ehakit.params.presets import load_rig
from ehakit.params.rig import PlantParams, Rig
from ehakit.params.spec import ParameterError, replace_checked
from ehakit.scenario import Scenario, load_scenario
from ehakit.sim.run import prepare

#: Plant parameters a randomised reset draws, as ± share of the rig's value, and the load:
#: the ranges of the Monte Carlo study in docs/studies.md
#: (``examples/studies/fast-light-robustness.toml``): ±20 % on beta, Ct, Ba, Af, Ja and
#: a load of 1-21 kg, each uniform.
STUDY_PERCENT = {"plant.beta": 20.0, "plant.Ct": 20.0, "plant.Ba": 20.0, "plant.Af": 20.0,
                 "plant.Ja": 20.0}  # fmt: skip
STUDY_LOAD = (1.0, 21.0)

_PLANT_FIELDS = {f.name for f in dataclasses.fields(PlantParams)} - {"mass"}


def study_ranges(rig: Rig) -> dict[str, tuple[float, float]]:
    """Default randomisation ranges around ``rig``: :data:`STUDY_PERCENT`, :data:`STUDY_LOAD`."""
    out = {}
    for key, pct in STUDY_PERCENT.items():
        nominal = getattr(rig.plant, key.split(".", 1)[1])
        out[key] = (nominal * (1 - pct / 100), nominal * (1 + pct / 100))
    out["scenario.load_mass"] = STUDY_LOAD
    return out


def check_ranges(ranges: Mapping, rig: Rig, scenario: Scenario) -> dict[str, tuple[float, float]]:
    """Validate ``{"plant.NAME" | "scenario.load_mass": (low, high)}``; raise naming the key."""
    out = {}
    for key, bounds in ranges.items():
        head, _, name = str(key).partition(".")
        if not (head == "plant" and name in _PLANT_FIELDS) and key != "scenario.load_mass":
            raise ParameterError(
                f"randomize: unknown key {key!r}; allowed: scenario.load_mass or plant.NAME "
                f"with NAME one of {', '.join(sorted(_PLANT_FIELDS))}"
            )
        try:
            low, high = (float(b) for b in bounds)
        except (TypeError, ValueError):
            raise ParameterError(
                f"randomize[{key!r}] = {bounds!r}; expected a (low, high) pair of numbers"
            ) from None
        if not (math.isfinite(low) and math.isfinite(high) and low <= high):
            raise ParameterError(
                f"randomize[{key!r}] = ({low:g}, {high:g}); need finite low <= high"
            )
        for value in (low, high):  # both ends must be valid parameter values
            if key == "scenario.load_mass":
                replace_checked(scenario, "scenario.", load_mass=value)
            else:
                replace_checked(rig.plant, "plant.", **{name: value})
        out[str(key)] = (low, high)
    return out


def resolve_ranges(randomize, rig: Rig, scenario: Scenario) -> dict[str, tuple[float, float]]:
    """``False``/``None`` -> no randomisation, ``True`` -> :func:`study_ranges`, a mapping -> it."""
    if randomize is None or randomize is False:
        return {}
    if randomize is True:
        return study_ranges(rig)
    if isinstance(randomize, Mapping):
        return check_ranges(randomize, rig, scenario)
    raise ParameterError(
        f"randomize = {randomize!r}; expected True, False or a mapping key -> (low, high)"
    )


def load_inputs(scenario, rig) -> tuple[Scenario, Rig]:
    """Scenario and rig objects from names, paths or objects (as :func:`ehakit.simulate`)."""
    scen = load_scenario(scenario) if isinstance(scenario, str) else scenario
    the_rig = load_rig() if rig is None else (load_rig(rig) if isinstance(rig, str) else rig)
    if not isinstance(scen, Scenario):
        raise ParameterError(f"scenario = {scenario!r}; expected a Scenario or a shipped name")
    if not isinstance(the_rig, Rig):
        raise ParameterError(f"rig = {rig!r}; expected a Rig, a preset name or a rig TOML path")
    return scen, the_rig


@dataclass(frozen=True)
class Episode:
    """Packed arrays of one episode (see :class:`ehakit.sim.run.LoopInputs`).

    ``noise`` has one value more than the run has samples: the observation after the
    last step needs an encoder reading too. Its first ``n_steps`` values are the ones
    :func:`ehakit.simulate` draws with the same seed.
    """

    plant: np.ndarray
    sensor: np.ndarray
    reference: np.ndarray
    x0: np.ndarray
    noise: np.ndarray
    n_steps: int
    eval_start: int
    u_scale: float
    params: dict[str, float]


def draw(ranges: dict[str, tuple[float, float]], rng: np.random.Generator) -> dict[str, float]:
    """One uniform draw per key, in sorted key order (so adding a key is reproducible)."""
    return {key: float(rng.uniform(*ranges[key])) for key in sorted(ranges)}


def build(scenario: Scenario, rig: Rig, params: dict[str, float], noise_seed: int) -> Episode:
    """Pack an episode of ``scenario`` on ``rig`` with the drawn ``params`` applied."""
    plant_values = {k.split(".", 1)[1]: v for k, v in params.items() if k.startswith("plant.")}
    if plant_values:
        rig = dataclasses.replace(rig, plant=replace_checked(rig.plant, "plant.", **plant_values))
    if "scenario.load_mass" in params:
        scenario = dataclasses.replace(scenario, load_mass=params["scenario.load_mass"])
    # Any controller packs the same plant side; PID is the cheapest to build.
    inputs = prepare(make_controller("pid"), scenario, rig, seed=noise_seed)
    n = inputs.n_steps
    noise = np.zeros(n + 1)
    if rig.sensor.noise_std > 0:
        noise = np.random.default_rng(noise_seed).normal(0.0, rig.sensor.noise_std, n + 1)
    return Episode(
        plant=inputs.plant,
        sensor=inputs.sensor,
        reference=inputs.reference,
        x0=inputs.x0,
        noise=noise,
        n_steps=n,
        eval_start=inputs.eval_start,
        u_scale=float(rig.plant.pump_speed_max),
        params=params,
    )
