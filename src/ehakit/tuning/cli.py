"""``ehakit tune``: a thin command over :func:`ehakit.tuning.tune`.

Register in ``ehakit/cli.py`` with ``app.command("tune")(tune_command)``.
"""

from __future__ import annotations

import shlex
import time
from pathlib import Path
from typing import Annotated

import typer

from ehakit.cli_common import (
    MAX_SEED,
    RigOption,
    guarded,
    progress_bar,
    resume_command,
    set_interrupt_hint,
)

ALL = ("esmobc", "pid", "pidvff", "stw")


@guarded
def tune_command(
    controller: Annotated[
        str,
        typer.Option(
            "--controller",
            "-c",
            help="esmobc, pid, pidvff, stw, all (each in turn), a plug-in or FILE.py:CLASS.",
        ),
    ],
    rig: RigOption = None,
    budget: Annotated[
        int,
        typer.Option(
            help="Candidates to evaluate per controller (each: every scenario on "
            "every plant variation)."
        ),
    ] = 150,
    seed: Annotated[
        int,
        typer.Option(min=0, max=MAX_SEED, help="Seeds the search, the variations and the noise."),
    ] = 0,
    out: Annotated[Path, typer.Option("--out", "-o", help="Output directory.")] = Path("tuning"),
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue the search checkpointed in OUT.")
    ] = False,
    force: Annotated[
        bool, typer.Option("--force", help="Replace an earlier tuning of the controller in OUT.")
    ] = False,
    variations: Annotated[
        int, typer.Option(help="Plant variations in the tuning set (the first is nominal).")
    ] = 8,
    holdout: Annotated[int, typer.Option(help="Held-out plant variations in the report.")] = 12,
    spread: Annotated[float, typer.Option(help="Relative spread of the variations.")] = 0.2,
    popsize: Annotated[int, typer.Option(help="CMA-ES population (0: its default).")] = 0,
    tune_duration: Annotated[
        float, typer.Option(help="Shorten longer scenarios to this [s] while tuning (0: whole).")
    ] = 30.0,
    workers: Annotated[
        int | None,
        typer.Option(min=1, help="Threads for the simulations (default: all cores)."),
    ] = None,
    loop_info: Annotated[
        bool, typer.Option(help="Add linearised loop radii to the report (ehakit.analysis).")
    ] = True,
) -> None:
    """Tune a controller's gains with CMA-ES, robust over plant variations, stability-checked.

    Writes OUT/<controller>-tuned.toml (use with simulate/reproduce --gains),
    OUT/<controller>-report.md and .json (tuned vs paper gains on held-out plants),
    a checkpoint and an evaluation log, and OUT/summary.md across the tuned controllers.
    """
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, TextColumn, TimeElapsedColumn

    from ehakit.tuning.driver import TuneSettings, preflight
    from ehakit.tuning.pipeline import tune

    if controller.lower() == "all":
        names = list(ALL)
    else:
        names = [controller if ".py:" in controller else controller.lower()]
    err = Console(stderr=True, highlight=False)
    con = Console(highlight=False)
    started = time.perf_counter()
    for name in names:
        settings = TuneSettings(
            controller=name, rig=rig or "", budget=budget, seed=seed,
            n_variations=variations, spread=spread, holdout=holdout, popsize=popsize,
            tune_duration=tune_duration,
        )  # fmt: skip
        preflight(settings, out, resume, force)
        set_interrupt_hint(
            lambda name=name: (
                "finished generations are kept; continue with: "
                + resume_command(
                    f"ehakit tune -c {shlex.quote(name)} --out {shlex.quote(str(out))} "
                    f"--budget {budget} --seed {seed} --resume",
                    replace={"-c": name, "--controller": name},
                )
                if (out / f"{name}-checkpoint.pkl").is_file()
                else None
            )
        )
        with progress_bar(
            TextColumn("[progress.description]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            console=err,
        ) as bar:
            search = bar.add_task(f"tuning {name}", total=budget, info="")
            runs = bar.add_task("  runs", total=1, info="")

            def progress(ev: dict, bar=bar, search=search, runs=runs, name=name) -> None:
                if ev["event"] == "runs":
                    bar.update(runs, completed=ev["done"], total=ev["total"])
                elif ev["event"] == "generation":
                    best = ev["best_J"]
                    info = (
                        f"gen {ev['generation']}  best J {best:.4g}"
                        if best is not None
                        else f"gen {ev['generation']}  no feasible candidate yet"
                    )
                    info += f"  rejected {ev['rejected']}  unstable {ev['unstable']}"
                    bar.update(search, completed=ev["evaluations"], info=info)
                elif ev["event"] == "holdout":
                    bar.update(search, description=f"held-out runs {name}")

            outcome = tune(settings, out, resume=resume, force=force, workers=workers,
                           progress=progress, loop_info=loop_info)  # fmt: skip
        h = outcome.report["holdout"]
        con.print(f"[bold]{name}[/bold]: held-out J tuned {_g(h['J'].get('tuned'))}, paper "
                  f"{_g(h['J'].get('paper'))}; target "
                  f"{'met' if h['target_met'] else 'not met'}")  # fmt: skip
        for scen, e in h["per_scenario"].items():
            r = e["ratios"]
            con.print(f"  {scen}: tuned/paper Me {_g(r['Me_deg'], '.3f')}, mu "
                      f"{_g(r['mu_deg'], '.3f')}, sigma {_g(r['sigma_deg'], '.3f')}, TV(u) "
                      f"{_g(r['u_tv'], '.3f')}")  # fmt: skip
        con.print(f"  wrote {outcome.files['gains']}, {outcome.files['report_md']}")
    summary = out / "summary.md"
    if summary.exists():
        con.print(f"summary: {summary}")
    con.print(f"total {time.perf_counter() - started:.0f} s")


def _g(v, spec: str = ".4g") -> str:
    return "n/a" if v is None else format(v, spec)


__all__ = ["tune_command"]
