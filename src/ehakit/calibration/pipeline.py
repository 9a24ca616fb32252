"""Calibrate the twin end to end: search, final evaluation, report and preset."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ehakit.calibration.driver import (
    BUDGETS,
    CHECKPOINT,
    EVALUATIONS,
    Budget,
    CalibrationSetup,
    ProgressFn,
    run_search,
)
from ehakit.calibration.space import CATALOGUE, DEFAULT_FIT, FIXED, ParameterSpace

#: What ``ehakit calibrate`` writes into OUT (the output-folder rule's ``planned``).
CALIBRATE_OUTPUTS = ("calibration.json", "report.md", "cells.png", "paper-rig.toml",
                     CHECKPOINT, EVALUATIONS)  # fmt: skip


def calibrate(
    out: str | Path,
    *,
    seed: int = 1,
    budget: str | Budget = "full",
    resume: bool = False,
    force: bool = False,
    workers: int | None = None,
    readings: Sequence[str] | None = None,
    params: Sequence[str] | None = None,
    progress: ProgressFn | None = None,
    command: str = "",
) -> dict:
    """Calibrate the twin and write the report into ``out``; return calibration.json's content.

    Parameters
    ----------
    out : path
        Output directory (checkpoint, evaluation log, report, preset).
    seed : int
        Seed of every random stream: the same seed gives the same fit.
    budget : str or Budget
        ``"smoke"``, ``"quick"``, ``"full"`` (see :data:`BUDGETS`) or a custom :class:`Budget`.
    resume, force : bool
        Continue the search checkpointed in ``out`` / discard it and start over.
    workers : int, optional
        Simulation threads (None: all cores).
    readings : sequence of str, optional
        Gain readings to try (default: all of ``GAIN_UNITS``).
    params : sequence of str, optional
        Rig keys to fit (default: :data:`DEFAULT_FIT`); each must be in :data:`CATALOGUE`.
    progress : callable, optional
        Called after every generation with a summary dict.
    command : str
        The command line recorded in the provenance.
    """
    from ehakit.calibration.report import evaluate_outcome, write_outputs
    from ehakit.control.base import GAIN_UNITS

    out = Path(out)
    the_budget = BUDGETS[budget] if isinstance(budget, str) else budget
    keys = tuple(params) if params else DEFAULT_FIT
    unknown = [k for k in keys if k not in CATALOGUE]
    if unknown:
        raise KeyError(
            f"unknown calibration parameter {unknown[0]!r}; known: {', '.join(CATALOGUE)}"
        )
    space = ParameterSpace(keys)
    fixed = {k: v for k, (v, _) in FIXED.items() if k not in keys}
    setup = CalibrationSetup(
        space=space,
        fixed=fixed,
        readings=tuple(readings) if readings else tuple(GAIN_UNITS),
        budget=the_budget,
        seed=seed,
    )
    from ehakit.outdir import output_folder

    if resume and force:
        raise ValueError("--resume and --force exclude each other")
    with output_folder(out, "calibrate", force=force, resume=resume,
                       planned=CALIBRATE_OUTPUTS, can_resume=True):  # fmt: skip
        state = run_search(out, setup, resume=resume, force=force, workers=workers,
                           progress=progress)  # fmt: skip
        outcome = evaluate_outcome(setup, state, workers)
        cmd = command or f"ehakit calibrate --out {out} --seed {seed} --budget {the_budget.name}"
        return write_outputs(out, setup, state, outcome, cmd)
