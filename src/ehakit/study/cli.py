"""Command-line entry points of studies: ``ehakit montecarlo`` and ``ehakit sweep``.

The functions are typer commands; ``ehakit.cli`` registers them, and
``python -m ehakit.study`` runs them on their own. They only parse options, show progress
and print; the work is in :mod:`ehakit.study.pipeline`.
"""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Annotated

import typer

from ehakit.cli_common import guarded, progress_bar, resume_command, set_interrupt_hint, typer_app

SpecArg = Annotated[Path, typer.Argument(help="Study spec (TOML).", show_default=False)]
OutOpt = Annotated[
    Path, typer.Option("--out", "-o", help="Output folder (new or empty).", show_default=False)
]
WorkersOpt = Annotated[
    int | None,
    typer.Option("--workers", "-j", min=1, help="Local engine threads (default: all cores)."),
]
SchedulerOpt = Annotated[
    str | None,
    typer.Option(
        "--scheduler",
        help="Dask scheduler address, tcp://HOST:8786 (default: $DASK_SCHEDULER_ADDRESS; "
        "unset: run locally).",
    ),
]
ResumeOpt = Annotated[
    bool, typer.Option("--resume", help="Continue the study in --out; skip finished chunks.")
]
ForceOpt = Annotated[
    bool,
    typer.Option("--force", help="Replace the study ehakit wrote in --out (other files are kept)."),
]
FiguresOpt = Annotated[bool, typer.Option("--figures/--no-figures", help="Write PNG figures.")]


def _progress():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        ProgressColumn,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )
    from rich.text import Text

    class RateColumn(ProgressColumn):
        def render(self, task):
            elapsed = task.finished_time if task.finished else task.elapsed
            if not elapsed or not task.completed:
                return Text("-- runs/s")
            return Text(f"{task.completed / elapsed:,.1f} runs/s")

    return progress_bar(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("runs"),
        RateColumn(),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
        transient=True,  # the summary line printed after it says what was done
    )


def _run(kind: str, spec, out, workers, scheduler, resume, force, figures):
    from rich.console import Console

    from ehakit.study.pipeline import run_study_file

    console = Console()
    set_interrupt_hint(
        lambda: (
            "finished chunks are kept; continue with: "
            + resume_command(
                f"ehakit {kind} {shlex.quote(str(spec))} --out {shlex.quote(str(out))} --resume"
            )
            if (Path(out) / "manifest.json").is_file()
            else "nothing was written"
        )
    )
    with _progress() as bar:
        task = bar.add_task(kind, total=None)
        started: dict[str, int] = {}

        def progress(done: int, total: int) -> None:
            if "first" not in started:
                # Runs already on disk do not count towards the rate.
                started["first"] = done
                bar.update(task, total=total - done, completed=0)
            bar.update(task, completed=done - started["first"])

        outcome = run_study_file(
            spec,
            out,
            kind=kind,
            workers=workers,
            scheduler=scheduler,
            resume=resume,
            force=force,
            progress=progress,
            figures=figures,
        )
    report = outcome.report
    console.print(
        f"{report.runs_computed} runs in {report.seconds:.1f} s "
        f"({report.rate:.1f} runs/s, {report.backend}); chunks computed "
        f"{len(report.computed)}, already done {len(report.skipped)}",
        highlight=False,
    )
    return console, outcome


@guarded
def montecarlo_command(
    spec: SpecArg,
    out: OutOpt,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    resume: ResumeOpt = False,
    force: ForceOpt = False,
    figures: FiguresOpt = True,
) -> None:
    """Run a Monte Carlo robustness study: one Parquet row per run, summary, worst runs."""
    from ehakit.study.spec import MONTECARLO
    from ehakit.study.summary import summary_table

    console, outcome = _run(MONTECARLO, spec, out, workers, scheduler, resume, force, figures)
    console.print(summary_table(outcome.summary))
    console.print(f"results in {out}/ (summary.json, summary.csv, chunks/, worst/, figures/)")


@guarded
def sweep_command(
    spec: SpecArg,
    out: OutOpt,
    workers: WorkersOpt = None,
    scheduler: SchedulerOpt = None,
    resume: ResumeOpt = False,
    force: ForceOpt = False,
    figures: FiguresOpt = True,
) -> None:
    """Sweep one or two parameters over a grid: maps of every index and of divergence."""
    from ehakit.study.maps import sweep_frame, sweep_table
    from ehakit.study.spec import SWEEP

    console, outcome = _run(SWEEP, spec, out, workers, scheduler, resume, force, figures)
    console.print(sweep_table(sweep_frame(outcome.report.folder, outcome.study), outcome.study))
    console.print(f"results in {out}/ (sweep.csv, chunks/, figures/map-*.png)")


app = typer_app(name="ehakit-study", help="Robustness studies: Monte Carlo and parameter sweeps.")
app.command("montecarlo")(montecarlo_command)
app.command("sweep")(sweep_command)
