"""The calibration objective: squared log-ratios of simulated to paper indexes.

    J(p) = sum over fitted cells of ln(sim_c(p) / paper_c)²

A cell whose run diverged counts as a factor :data:`PENALTY_RATIO` off, so J stays finite
and a diverging candidate is always worse than any finishing one within that factor.

The search minimises ``J + w P``: P is a plausibility penalty, zero while every fitted run
keeps its chamber pressures below 90 % of the relief cracking pressure and above vapour
pressure plus 10 kPa, and its command off the pump limit for at least half of the
evaluation window; each term reaches 1 per run at the relief setting, at vapour pressure,
or with the command pinned at the limit throughout. The first two are the issue's own
checks: a twin that hammers its relief valves to match a table is no twin of a rig tested
with a 1 kg load. The third keeps the baselines what the paper describes, linear-range
controllers tuned to their stability limit, not relays between the pump limits (which the
unpenalised fit otherwise finds). ``w = 0`` switches P off (and the logs it needs).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pandas as pd

from ehakit.calibration.space import ParameterSpace
from ehakit.calibration.targets import BASELINES, INDEX_COLUMNS, Cell
from ehakit.control import make_controller
from ehakit.control.base import Controller
from ehakit.params.rig import PlantParams, Rig
from ehakit.params.spec import ParameterError
from ehakit.scenario import Scenario, load_scenario
from ehakit.sim.batch import RunSpec, simulate_batch
from ehakit.sim.kernel import COL, FULL_COLUMNS

# A diverged run (or an invalid candidate) scores as if each of its indexes were 100x off.
PENALTY_RATIO = 100.0
"""The ratio a diverged run (or an invalid candidate) scores for each of its indexes [-]."""
# The pressure penalty starts at this share of the relief cracking pressure (absolute) ...
PRESSURE_MARGIN = 0.9
# ... the cavitation penalty this far [Pa] above vapour pressure (the plant's floor band) ...
CAVITATION_BAND = 1.0e4
# ... and the saturation penalty at this share of the window with the command at the limit.
SATURATION_SHARE = 0.5
# Bytes of logs one batch call may hold when peaks are needed.
LOG_BYTES = 48 * 2**20
CellKey = tuple[str, str, str]
PairKey = tuple[str, str]


@dataclass(frozen=True)
class Evaluation:
    """One candidate: unit coordinates, physical values, objective and simulated cells.

    ``f = fit + penalty`` is what the search minimises: ``fit`` is J over the fitted cells,
    ``penalty`` the weighted plausibility penalty. ``sims`` maps ``(scenario, controller,
    index)`` to the simulated index [deg] (NaN if the run diverged); ``peaks`` maps
    ``"scenario/controller"`` to ``[max, min]`` chamber pressure [Pa abs] over the run and
    the share of the window at the pump limit (empty if the penalty is off); ``diverged``
    lists ``"scenario/controller: reason"``.
    """

    z: tuple[float, ...]
    values: dict[str, float]
    f: float
    sims: dict[CellKey, float]
    diverged: tuple[str, ...] = ()
    fit: float = math.nan
    penalty: float = 0.0
    peaks: dict[str, list[float]] = field(default_factory=dict)

    def to_dict(self) -> dict:
        """Plain data for the evaluation log (JSON)."""
        return {
            "z": list(self.z),
            "values": self.values,
            "f": self.f,
            "fit": self.fit,
            "penalty": self.penalty,
            "sims": {"/".join(k): v for k, v in self.sims.items()},
            "peaks": self.peaks,
            "diverged": list(self.diverged),
        }

    @classmethod
    def from_dict(cls, data: Mapping) -> Evaluation:
        """Inverse of :meth:`to_dict`."""
        return cls(
            z=tuple(data["z"]),
            values=dict(data["values"]),
            f=float(data["f"]),
            sims={tuple(k.split("/")): float(v) for k, v in data["sims"].items()},
            diverged=tuple(data.get("diverged", ())),
            fit=float(data.get("fit", data["f"])),
            penalty=float(data.get("penalty", 0.0)),
            peaks={k: list(v) for k, v in data.get("peaks", {}).items()},
        )


class Simulated(NamedTuple):
    """What :meth:`Objective.simulate` returns per value set."""

    sims: dict[CellKey, float]
    diverged: tuple[str, ...]
    peaks: dict[PairKey, tuple[float, float, float]]
    plant: PlantParams | None


def log_ratio(sim: float, paper: float) -> float:
    """ln(sim/paper), with NaN or non-positive ``sim`` and far-off ratios capped at the penalty."""
    cap = math.log(PENALTY_RATIO)
    if not (sim > 0 and math.isfinite(sim)):
        return cap
    return min(max(math.log(sim / paper), -cap), cap)


def score(sims: Mapping[CellKey, float], cells: Iterable[Cell]) -> float:
    """J = sum of squared log-ratios over ``cells`` (dimensionless)."""
    return float(sum(log_ratio(sims.get(c.key, math.nan), c.paper) ** 2 for c in cells))


def plausibility_penalty(p_max: float, p_min: float, at_limit: float, plant: PlantParams) -> float:
    """Plausibility penalty of one run from its chamber pressure extremes [Pa abs] and the
    share ``at_limit`` [-] of its evaluation window with the command at the pump limit.

    0 while ``p_min >= p_vapour + 10 kPa``, ``p_max <= 0.9 x`` the relief cracking pressure
    and ``at_limit <= 0.5``; each term grows quadratically and reaches 1 at the relief
    setting, at vapour pressure, or at ``at_limit = 1``.
    """
    relief = plant.p_tank + plant.relief_setting
    over = max(0.0, (p_max / relief - PRESSURE_MARGIN) / (1.0 - PRESSURE_MARGIN))
    under = max(0.0, (plant.p_vapour + CAVITATION_BAND - p_min) / CAVITATION_BAND)
    pinned = max(0.0, (at_limit - SATURATION_SHARE) / (1.0 - SATURATION_SHARE))
    terms = (over, under, pinned)
    if not all(math.isfinite(t) for t in terms):
        return PENALTY_RATIO
    return float(sum(t * t for t in terms))


def _batched(runs: Sequence[RunSpec], workers: int | None, peaks: bool):
    """Batch table of ``runs`` and, if ``peaks``, each run's (max, min) chamber pressure
    [Pa abs] and share of its evaluation window with the command at the pump limit.

    With ``peaks`` the runs go in memory-bounded chunks of equal length, since these need
    the full logs; the logs are dropped as soon as their extremes are taken.
    """
    if not peaks:
        return simulate_batch(runs, workers=workers).table, None
    order: dict[int, list[int]] = {}
    for i, r in enumerate(runs):
        order.setdefault(r.scenario.n_steps(r.rig.timing.sample_time), []).append(i)
    tables, extremes = [None] * len(runs), [(math.nan, math.nan, math.nan)] * len(runs)
    for n_steps, members in order.items():
        per = max(2, LOG_BYTES // (n_steps * len(FULL_COLUMNS) * 8))
        for c0 in range(0, len(members), per):
            idx = members[c0 : c0 + per]
            batch = simulate_batch([runs[i] for i in idx], workers=workers, keep_logs=True)
            for j, i in enumerate(idx):
                tables[i] = batch.table.iloc[j]
                log = batch.logs[j]
                if len(log):
                    run = runs[i]
                    p = log[:, COL["p1"] : COL["p2"] + 1]
                    u = log[run.scenario.eval_start(run.rig.timing.sample_time) :, COL["u"]]
                    limit = run.rig.plant.pump_speed_max * (1 - 1e-9)
                    share = float(np.mean(np.abs(u) >= limit)) if len(u) else math.nan
                    extremes[i] = (float(p.max()), float(p.min()), share)
    return pd.DataFrame(tables).reset_index(drop=True), extremes


def baseline_controllers(gain_units: str) -> dict[str, Controller]:
    """The paper's baselines with their published gains read in ``gain_units``, and ESMOBC."""
    out = {name: make_controller(name, gain_units=gain_units) for name in BASELINES}
    out["esmobc"] = make_controller("esmobc")
    return out


@dataclass
class Objective:
    """J over ``cells`` for candidates in ``space``, simulated on ``base`` with overrides.

    Parameters
    ----------
    space : ParameterSpace
        The fitted parameters.
    base : Rig
        The rig the twin starts from; ``fixed`` and then each candidate's values override it.
    gain_units : str
        Unit reading of the baseline gains (see ``ehakit.control.base.GAIN_UNITS``).
    cells : sequence of Cell
        Targets; only these enter J (the paper's Tables 2 and 4 baselines by default).
    fixed : mapping, optional
        Rig overrides applied before the candidate's values (the unfitted twin settings).
    scenarios : mapping, optional
        Scenario objects by name, to replace the shipped ones (tests use short ones).
    workers : int, optional
        Threads of the batch engine (None: all cores).
    plausibility_weight : float
        Weight ``w`` of the plausibility penalty (0: off, no logs needed).
    """

    space: ParameterSpace
    base: Rig
    gain_units: str
    cells: Sequence[Cell]
    fixed: Mapping[str, float] = field(default_factory=dict)
    scenarios: Mapping[str, Scenario] = field(default_factory=dict)
    workers: int | None = None
    plausibility_weight: float = 1.0

    def __post_init__(self) -> None:
        self.controllers = baseline_controllers(self.gain_units)
        self._fixed_rig = self.base.with_overrides(dict(self.fixed)) if self.fixed else self.base
        self._scen: dict[str, Scenario] = {}
        for c in self.cells:
            if c.scenario not in self._scen:
                self._scen[c.scenario] = self.scenarios.get(c.scenario) or load_scenario(c.scenario)

    @property
    def fixed_rig(self) -> Rig:
        """The base rig with the fixed (unfitted) settings applied."""
        return self._fixed_rig

    def scenario(self, name: str) -> Scenario:
        """The scenario object used for ``name``."""
        if name not in self._scen:
            self._scen[name] = self.scenarios.get(name) or load_scenario(name)
        return self._scen[name]

    def twin(self, values: Mapping[str, float]) -> Rig:
        """The twin rig for physical ``values`` (fixed settings, then the fitted values)."""
        return self.space.apply(self._fixed_rig, values)

    def simulate(
        self,
        value_sets: Sequence[Mapping[str, float]],
        cells: Sequence[Cell] | None = None,
        peaks: bool | None = None,
    ) -> list[Simulated]:
        """Simulated indexes of ``cells`` (default: the fitted cells) for each value set.

        ``peaks`` (default: whether the penalty is on) also returns each run's chamber
        pressure extremes and share of the window at the pump limit. Value sets may hold
        fixed keys as well as fitted ones; a set the rig's ranges reject gives NaN for every
        cell.
        """
        cells = list(self.cells if cells is None else cells)
        want_peaks = self.plausibility_weight > 0 if peaks is None else peaks
        pairs = sorted({(c.scenario, c.controller) for c in cells})
        runs: list[RunSpec] = []
        owner: list[tuple[int, str, str]] = []
        failed: list[list[str]] = [[] for _ in value_sets]
        plants: list[PlantParams | None] = [None] * len(value_sets)
        for i, values in enumerate(value_sets):
            try:
                rig = self.twin(values)
            except ParameterError as exc:
                failed[i].append(f"invalid candidate: {exc}")
                continue
            plants[i] = rig.plant
            for scen, ctrl in pairs:
                runs.append(RunSpec(self.controllers[ctrl], self.scenario(scen), rig))
                owner.append((i, scen, ctrl))
        sims: list[dict[CellKey, float]] = [{} for _ in value_sets]
        extremes: list[dict[PairKey, tuple[float, float, float]]] = [{} for _ in value_sets]
        if runs:
            table, ext = _batched(runs, self.workers, want_peaks)
            for k, (row, (i, scen, ctrl)) in enumerate(
                zip(table.itertuples(index=False), owner, strict=True)
            ):
                if row.diverged:
                    failed[i].append(f"{scen}/{ctrl}: {row.reason} at t = {row.diverge_time:.3f} s")
                for index, column in INDEX_COLUMNS.items():
                    value = math.nan if row.diverged else float(getattr(row, column))
                    sims[i][(scen, ctrl, index)] = value
                if ext is not None:
                    extremes[i][(scen, ctrl)] = ext[k]
        for got in sims:
            for c in cells:
                got.setdefault(c.key, math.nan)
        return [
            Simulated(got, tuple(why), ext, plant)
            for got, why, ext, plant in zip(sims, failed, extremes, plants, strict=True)
        ]

    def penalty(self, result: Simulated) -> float:
        """Weighted plausibility penalty ``w P`` of one simulated value set."""
        if self.plausibility_weight <= 0:
            return 0.0
        if result.plant is None:
            return self.plausibility_weight * PENALTY_RATIO
        total = sum(plausibility_penalty(*peak, result.plant) for peak in result.peaks.values())
        return self.plausibility_weight * total

    def evaluate(self, zs: Sequence[Sequence[float]]) -> list[Evaluation]:
        """Evaluate unit-cube candidates ``zs`` in one batch."""
        value_sets = [self.space.decode(z) for z in zs]
        out = []
        for z, values, res in zip(zs, value_sets, self.simulate(value_sets), strict=True):
            fit = score(res.sims, self.cells)
            pen = self.penalty(res)
            out.append(
                Evaluation(
                    z=tuple(float(v) for v in np.clip(z, 0.0, 1.0)),
                    values=values,
                    f=fit + pen,
                    sims=res.sims,
                    diverged=res.diverged,
                    fit=fit,
                    penalty=pen,
                    peaks={"/".join(k): list(v) for k, v in res.peaks.items()},
                )
            )
        return out

    def __call__(self, z: Sequence[float]) -> float:
        """J + w P at one unit-cube point."""
        return self.evaluate([z])[0].f
