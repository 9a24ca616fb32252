"""``ehakit calibrate``: the typer command (registered by ``ehakit.cli``).

The command is a thin layer: it builds a :class:`~ehakit.calibration.driver.CalibrationSetup`,
runs :func:`~ehakit.calibration.calibrate`, and shows progress on stderr.
"""

from __future__ import annotations

import shlex
import sys
from pathlib import Path
from typing import Annotated

import typer

from ehakit.cli_common import (
    MAX_SEED,
    CliError,
    guarded,
    progress_bar,
    resume_command,
    set_interrupt_hint,
)

BUDGET_HELP = "Search effort: smoke (plumbing check), quick (minutes) or full (the shipped fit)."


@guarded
def calibrate_command(
    out: Annotated[
        Path,
        typer.Option(
            "--out", "-o", help="Directory for calibration.json, report.md, paper-rig.toml."
        ),
    ] = Path("calibration"),
    seed: Annotated[
        int,
        typer.Option(min=0, max=MAX_SEED, help="Seed of the CMA-ES streams (same seed, same fit)."),
    ] = 1,
    budget: Annotated[str, typer.Option(help=BUDGET_HELP)] = "full",
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the search checkpointed in OUT.")
    ] = False,
    force: Annotated[
        bool, typer.Option("--force", help="Discard a calibration already in OUT and start over.")
    ] = False,
    workers: Annotated[
        int | None, typer.Option(min=1, help="Simulation threads (default: all cores).")
    ] = None,
    readings: Annotated[
        str | None,
        typer.Option(help="Comma-separated gain readings to try (default: all four)."),
    ] = None,
    params: Annotated[
        str | None,
        typer.Option(help="Comma-separated rig keys to fit (default: the documented set)."),
    ] = None,
) -> None:
    """Fit the truth plant to the baselines of Tables 2 and 4; hold out Table 3; predict ESMOBC.

    Writes OUT/calibration.json (one entry per table cell, fitted parameters with bounds),
    OUT/report.md (+ cells.png), OUT/paper-rig.toml (the preset with provenance), and keeps
    OUT/checkpoint.pkl and OUT/evaluations.jsonl so --resume loses no finished generation.
    """
    from ehakit.calibration import calibrate
    from ehakit.calibration.driver import BUDGETS
    from ehakit.calibration.pipeline import CALIBRATE_OUTPUTS
    from ehakit.control.base import GAIN_UNITS
    from ehakit.outdir import check_output

    if budget not in BUDGETS:
        raise CliError(f"--budget {budget!r}; choose from {', '.join(BUDGETS)}")
    chosen = tuple(r.strip() for r in readings.split(",")) if readings else tuple(GAIN_UNITS)
    bad = [r for r in chosen if r not in GAIN_UNITS]
    if bad:
        raise CliError(f"--readings {bad[0]!r}; allowed: {', '.join(GAIN_UNITS)}")
    check_output(out, "calibrate", force=force, resume=resume, planned=CALIBRATE_OUTPUTS,
                 can_resume=True)  # fmt: skip
    set_interrupt_hint(
        lambda: (
            "finished generations are kept; continue with: "
            + resume_command(
                f"ehakit calibrate --out {shlex.quote(str(out))} --seed {seed} --budget {budget} "
                "--resume"
            )
            if (out / "checkpoint.pkl").is_file()
            else None
        )
    )
    keys = tuple(k.strip() for k in params.split(",")) if params else None
    command = "ehakit calibrate " + " ".join(sys.argv[2:]) if len(sys.argv) > 2 else ""
    if not command:
        command = f"ehakit calibrate --out {out} --seed {seed} --budget {budget}"

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn

    con = Console(stderr=True, highlight=False)
    with progress_bar(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=con,
    ) as bar:
        task = bar.add_task("calibrating", total=None)

        def progress(info: dict) -> None:
            bar.update(
                task,
                total=info["total"],
                completed=info["done"],
                description=(
                    f"{info['stage']} {info['gain_units']} gen {info['generation']}: "
                    f"best J {info['best_f']:.3f}"
                ),
            )

        doc = calibrate(
            out,
            seed=seed,
            budget=budget,
            resume=resume,
            force=force,
            workers=workers,
            readings=chosen,
            params=keys,
            progress=progress,
            command=command,
        )
    fit = [c for c in doc["cells"] if c["role"] == "fit"]
    worst = max((abs(c["error_pct"]) for c in fit if c["error_pct"] is not None), default=None)
    print(
        f"gain_units {doc['gain_units']}: J = {doc['objective']:.4f}, worst fitted cell "
        f"{'—' if worst is None else f'{worst:.0f} %'}; {doc['evaluations']} candidates in "
        f"{doc['wall_time_s'] / 60:.1f} min; wrote {out}/calibration.json, report.md, "
        "paper-rig.toml"
    )
