"""``ehakit calibrate``: the typer command (registered by ``ehakit.cli``).

A thin layer over :func:`ehakit.evidence.pipeline.calibrate`: check the options and the
output folder, show progress on stderr, print the summary sentences.
"""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Annotated

import typer

from ehakit.cli_common import MAX_SEED, CliError, guarded, resume_command, set_interrupt_hint

BUDGET_HELP = (
    "Sampler effort: smoke (plumbing), quick (minutes), standard (the shipped ensembles) or "
    "full (10^4 evaluations per posterior)."
)


@guarded
def calibrate_command(
    out: Annotated[
        Path,
        typer.Option("--out", "-o", help="Folder for the chains, summary, report, ensembles."),
    ] = Path("calibration"),
    budget: Annotated[str, typer.Option(help=BUDGET_HELP)] = "standard",
    seed: Annotated[
        int, typer.Option(min=0, max=MAX_SEED, help="Seed of the sampler (same seed, same chain).")
    ] = 1,
    evidence: Annotated[
        str,
        typer.Option(
            metavar="NAME,...",
            help="Posteriors to sample: tables (the 27 baseline cells), text (the paper's "
            "statements), both. The comparison needs all three.",
        ),
    ] = "tables,text,both",
    params: Annotated[
        str | None,
        typer.Option(
            metavar="KEY,...",
            help="Restrict the prior to these parameters (the others stay at Table 1); "
            "default: all (docs/evidence.md).",
        ),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the chains written in OUT.")
    ] = False,
    force: Annotated[
        bool, typer.Option("--force", help="Replace what ehakit wrote in OUT and start over.")
    ] = False,
    workers: Annotated[
        int | None, typer.Option(min=1, help="Simulation threads (default: all cores).")
    ] = None,
) -> None:
    """Sample the rigs the paper's evidence allows (emcee on the batch engine).

    Three posteriors over the prior of docs/evidence.md: from the 27 baseline cells of
    Tables 2-4, from the paper's qualitative statements, and from both. ESMOBC's cells are
    never fitted: they are predicted. Writes OUT/chains (resumable), OUT/summary.json,
    OUT/report.md, OUT/corner.png, OUT/ensembles/*.parquet and OUT/presets/*.toml.
    """
    from ehakit.evidence.likelihood import EVIDENCE
    from ehakit.evidence.pipeline import CALIBRATE_OUTPUTS, calibrate
    from ehakit.evidence.prior import PRIOR
    from ehakit.evidence.sampler import BUDGETS
    from ehakit.outdir import check_output

    if budget not in BUDGETS:
        raise CliError(f"--budget {budget!r}; choose from {', '.join(BUDGETS)}")
    chosen = tuple(e.strip() for e in evidence.split(",") if e.strip())
    bad = [e for e in chosen if e not in EVIDENCE]
    if not chosen or bad:
        raise CliError(f"--evidence {evidence!r}; choose from {', '.join(EVIDENCE)}")
    if len(set(chosen)) != len(chosen):
        raise CliError(f"--evidence {evidence!r} names one posterior twice")
    keys = tuple(k.strip() for k in params.split(",")) if params else None
    known = [p.key for p in PRIOR]
    if keys is not None:
        unknown = [k for k in keys if k not in known]
        if unknown or not keys:
            raise CliError(f"--params {unknown[0] if unknown else params!r} is not a prior "
                           f"parameter; known: {', '.join(known)}")  # fmt: skip
        if len(set(keys)) != len(keys):
            raise CliError(f"--params {params!r} names a parameter twice")
    if resume and force:
        raise CliError("--resume and --force exclude each other")
    check_output(out, "calibrate", force=force, resume=resume, planned=CALIBRATE_OUTPUTS,
                 can_resume=True)  # fmt: skip
    fallback = (
        f"ehakit calibrate --out {shlex.quote(str(out))} --budget {budget} --seed {seed} "
        f"--evidence {evidence}" + (f" --params {params}" if params else "")
    )
    set_interrupt_hint(
        lambda: (
            "finished chunks are kept; continue with: " + resume_command(fallback)
            if (out / "chains").is_dir()
            else None
        )
    )

    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    con = Console(stderr=True, highlight=False)
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=con,
    ) as bar:
        task = bar.add_task("sampling", total=None)

        def progress(info: dict) -> None:
            bar.update(
                task,
                total=info["total"],
                completed=info["done"],
                description=(
                    f"{info['evidence']}: step {info['done']}, best log posterior "
                    f"{info['best']:.1f}, {info['evaluations']} rigs"
                ),
            )

        doc = calibrate(
            out,
            budget=budget,
            seed=seed,
            evidence=chosen,
            resume=resume,
            force=force,
            workers=workers,
            params=keys,
            progress=progress,
            command=fallback,
        )
    for sentence in doc["analysis"]["summary"]:
        typer.echo(f"- {sentence}")
    typer.echo(
        f"wrote {out}/summary.json, report.md, corner.png, ensembles/, presets/ "
        f"({', '.join(doc['ensembles'].values())})"
    )
