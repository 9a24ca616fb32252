"""The optimiser driver: CMA-ES per gain reading, checkpointed every generation.

Stage 1 (screen) runs a short CMA-ES from the same start for every unit reading of the
baseline gains. Stage 2 continues the search of the reading with the lowest objective.
After every generation the driver appends the generation's evaluations to
``evaluations.jsonl`` and pickles the whole search state (CMA-ES objects and their random
streams) to ``checkpoint.pkl``, so ``resume=True`` continues exactly where a stopped run
was; a generation evaluated but not yet checkpointed is replayed from the evaluation log
without simulating it again. The same seed gives the same candidates and the same result.
"""

from __future__ import annotations

import math
import os
import pickle
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ehakit import __version__, jsonio
from ehakit.calibration.objective import Evaluation, Objective
from ehakit.calibration.space import DEFAULT_FIT, FIXED, ParameterSpace
from ehakit.calibration.targets import Cell, fit_cells
from ehakit.control.base import GAIN_UNITS
from ehakit.params.presets import load_rig

CHECKPOINT = "checkpoint.pkl"
EVALUATIONS = "evaluations.jsonl"
CHECKPOINT_FORMAT = 1


@dataclass(frozen=True)
class Budget:
    """How much search: candidates per generation and generations per stage.

    ``screen_generations`` are spent on every gain reading, ``generations`` more on the
    winner; ``sigma0`` is the initial CMA-ES step in unit-cube coordinates.
    """

    name: str
    popsize: int
    screen_generations: int
    generations: int
    sigma0: float = 0.25

    def evaluations(self, readings: int) -> int:
        """Upper bound on candidates evaluated (CMA-ES may stop a stage early)."""
        return self.popsize * (readings * self.screen_generations + self.generations)


BUDGETS = {
    # Plumbing check (tests, CI): a few candidates.
    "smoke": Budget("smoke", popsize=4, screen_generations=1, generations=1),
    # A look at the landscape in a few minutes.
    "quick": Budget("quick", popsize=10, screen_generations=5, generations=15),
    # The shipped calibration: 6.9 min measured on the shared 2-core machine (1440 candidates).
    "full": Budget("full", popsize=12, screen_generations=10, generations=80),
}
"""The named search budgets of ``ehakit calibrate --budget`` (population, generations,
screening generations)."""


@dataclass
class Stage:
    """The search state of one gain reading."""

    gain_units: str
    es: object
    rng: dict
    generation: int = 0
    target: int = 0
    best: dict | None = None
    history: list[dict] = field(default_factory=list)
    stopped: str = ""

    @property
    def best_f(self) -> float:
        """Lowest objective found so far (inf before the first generation)."""
        return math.inf if self.best is None else float(self.best["f"])

    @property
    def done(self) -> bool:
        """Finished its generations or stopped by CMA-ES's own criteria."""
        return self.generation >= self.target or bool(self.stopped)


@dataclass
class SearchState:
    """Everything a resumed run needs: configuration, stages, chosen reading, wall time."""

    config: dict
    stages: dict[str, Stage]
    chosen: str = ""
    wall_time: float = 0.0
    evaluations: int = 0
    format: int = CHECKPOINT_FORMAT


@dataclass(frozen=True)
class CalibrationSetup:
    """What a calibration fits and how; the pieces ``config`` is made of.

    Parameters
    ----------
    space : ParameterSpace
        Fitted parameters.
    base_rig : str
        Preset or TOML the twin starts from.
    fixed : dict
        Unfitted overrides of the twin, ``{key: value}``.
    readings : tuple of str
        Gain readings tried.
    cells : tuple of Cell
        Fitted cells.
    budget : Budget
        Search effort.
    seed : int
        Seed of every random stream.
    scenarios : dict
        Optional scenario replacements (tests).
    plausibility_weight : float
        Weight of the plausibility penalty in the searched objective (0: off).
    """

    space: ParameterSpace
    base_rig: str = "air-friction-rig"
    fixed: dict = field(
        default_factory=lambda: {k: v for k, (v, _) in FIXED.items() if k not in DEFAULT_FIT}
    )
    readings: tuple[str, ...] = tuple(GAIN_UNITS)
    cells: tuple[Cell, ...] = field(default_factory=lambda: tuple(fit_cells()))
    budget: Budget = BUDGETS["full"]
    seed: int = 1
    scenarios: dict = field(default_factory=dict)
    plausibility_weight: float = 1.0

    def config(self) -> dict:
        """Plain-data identity of the search; a resume must match it exactly."""
        return {
            "version": __version__,
            "params": [p.to_dict() for p in self.space.params],
            "base_rig": self.base_rig,
            "fixed": dict(self.fixed),
            "readings": list(self.readings),
            "cells": [c.to_dict() for c in self.cells],
            "budget": asdict(self.budget),
            "seed": self.seed,
            "scenarios": sorted(self.scenarios),
            "plausibility_weight": self.plausibility_weight,
        }

    def objective(self, gain_units: str, workers: int | None) -> Objective:
        """The objective for one reading."""
        return Objective(
            self.space,
            load_rig(self.base_rig),
            gain_units,
            self.cells,
            fixed=self.fixed,
            scenarios=self.scenarios,
            workers=workers,
            plausibility_weight=self.plausibility_weight,
        )


class ResumeError(RuntimeError):
    """A checkpoint exists but cannot be used as asked (message says why and what to do)."""


def _new_stage(setup: CalibrationSetup, index: int, gain_units: str) -> Stage:
    import cma

    seed = setup.seed * 1000 + index + 1  # cma treats seed 0 as "random": never pass it
    opts = {
        "bounds": [0.0, 1.0],
        "seed": seed,
        "popsize": setup.budget.popsize,
        "verbose": -9,
        "tolflatfitness": 10,
    }
    es = cma.CMAEvolutionStrategy(list(setup.space.start()), setup.budget.sigma0, opts)
    # cma draws from numpy's global stream, seeded above: keep each stage's stream apart.
    return Stage(gain_units, es, _rng_state(), target=setup.budget.screen_generations)


def _rng_state() -> dict:
    state = np.random.get_state(legacy=False)
    return state


def _save(out: Path, state: SearchState) -> None:
    tmp = out / (CHECKPOINT + ".tmp")
    with tmp.open("wb") as fh:
        pickle.dump(state, fh)
    os.replace(tmp, out / CHECKPOINT)


def _load_log(out: Path) -> dict[tuple, dict]:
    """Evaluations already done, keyed by (reading, generation, rounded z)."""
    cache: dict[tuple, dict] = {}
    path = out / EVALUATIONS
    if not path.is_file():
        return cache
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            rec = jsonio.loads(line)
        except ValueError:  # a line cut short by a kill
            continue
        cache[(rec["gain_units"], rec["generation"], _zkey(rec["z"]))] = rec
    return cache


def _zkey(z: Sequence[float]) -> tuple:
    return tuple(round(float(v), 12) for v in z)


def load_state(out: Path) -> SearchState:
    """Read ``out/checkpoint.pkl``."""
    with (out / CHECKPOINT).open("rb") as fh:
        state = pickle.load(fh)
    if getattr(state, "format", None) != CHECKPOINT_FORMAT:
        raise ResumeError(f"{out / CHECKPOINT} has an unknown format; rerun with --force")
    return state


def prepare_out(out: Path, setup: CalibrationSetup, resume: bool, force: bool) -> SearchState:
    """Create or reopen the output directory and return the search state to continue."""
    out.mkdir(parents=True, exist_ok=True)
    has_state = (out / CHECKPOINT).is_file()
    if has_state and resume:
        state = load_state(out)
        if state.config != setup.config():
            raise ResumeError(
                f"{out} holds a calibration with different settings (seed, budget, parameters "
                "or cells); resume with the same ones, or use --force to start over"
            )
        return state
    if (has_state or (out / EVALUATIONS).is_file()) and not force:
        raise ResumeError(f"{out} already holds a calibration; use --resume or --force")
    # --force: the output-folder rule (ehakit.outdir) already deleted what ehakit wrote.
    stages = {u: _new_stage(setup, i, u) for i, u in enumerate(setup.readings)}
    return SearchState(config=setup.config(), stages=stages)


ProgressFn = Callable[[dict], None]


def _run_generation(
    stage: Stage, objective: Objective, out: Path, cache: dict, state: SearchState
) -> dict:
    """Ask, evaluate (or replay from the log), tell; append the log; return a summary."""
    np.random.set_state(stage.rng)
    es = stage.es
    zs = [np.asarray(z, dtype=float) for z in es.ask()]
    stage.rng = _rng_state()
    keys = [(stage.gain_units, stage.generation, _zkey(z)) for z in zs]
    todo = [i for i, k in enumerate(keys) if k not in cache]
    fresh = objective.evaluate([zs[i] for i in todo]) if todo else []
    evals: list[Evaluation] = [None] * len(zs)  # type: ignore[list-item]
    for i, ev in zip(todo, fresh, strict=True):
        evals[i] = ev
    for i, k in enumerate(keys):
        if evals[i] is None:
            evals[i] = Evaluation.from_dict(cache[k])
    if fresh:
        with (out / EVALUATIONS).open("a") as fh:
            for i, ev in zip(todo, fresh, strict=True):
                rec = {"gain_units": stage.gain_units, "generation": stage.generation}
                rec.update(ev.to_dict())
                rec["z"] = [float(v) for v in zs[i]]
                fh.write(jsonio.dumps(rec, indent=None) + "\n")
    fs = [ev.f for ev in evals]
    es.tell([list(z) for z in zs], fs)
    best = min(evals, key=lambda e: e.f)
    if best.f < stage.best_f:
        stage.best = best.to_dict()
    summary = {
        "gain_units": stage.gain_units,
        "generation": stage.generation,
        "best_f": float(best.f),
        "best_fit": float(best.fit),
        "best_penalty": float(best.penalty),
        "median_f": float(np.median(fs)),
        "sigma": float(es.sigma),
        "diverged": int(sum(bool(ev.diverged) for ev in evals)),
        "replayed": len(zs) - len(todo),
    }
    stage.history.append(summary)
    stage.generation += 1
    state.evaluations += len(todo)
    stop = es.stop()
    if stop and stage.generation < stage.target:
        stage.stopped = ", ".join(f"{k}={v}" for k, v in stop.items())
    return summary


def run_search(
    out: Path,
    setup: CalibrationSetup,
    *,
    resume: bool = False,
    force: bool = False,
    workers: int | None = None,
    progress: ProgressFn | None = None,
) -> SearchState:
    """Run (or continue) the screen and the main search; return the final state.

    ``progress`` is called after every generation with its summary plus ``stage``,
    ``done`` and ``total`` (generations).
    """
    state = prepare_out(out, setup, resume, force)
    cache = _load_log(out)
    objectives: dict[str, Objective] = {}
    t_start = time.perf_counter()
    wall0 = state.wall_time
    budget = setup.budget
    total = budget.screen_generations * len(setup.readings) + budget.generations

    def done_count() -> int:
        return sum(min(s.generation, s.target) for s in state.stages.values())

    def step(stage: Stage, label: str) -> None:
        if stage.gain_units not in objectives:
            objectives[stage.gain_units] = setup.objective(stage.gain_units, workers)
        summary = _run_generation(stage, objectives[stage.gain_units], out, cache, state)
        state.wall_time = wall0 + time.perf_counter() - t_start
        _save(out, state)
        if progress is not None:
            progress({**summary, "stage": label, "done": done_count(), "total": total})

    for stage in state.stages.values():
        while not stage.done:
            step(stage, "screen")
    if not state.chosen:
        state.chosen = min(state.stages.values(), key=lambda s: s.best_f).gain_units
        winner = state.stages[state.chosen]
        winner.target = budget.screen_generations + budget.generations
        winner.stopped = ""
        _save(out, state)
    winner = state.stages[state.chosen]
    while not winner.done:
        step(winner, "main")
    state.wall_time = wall0 + time.perf_counter() - t_start
    _save(out, state)
    return state
