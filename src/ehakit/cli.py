"""The ``ehakit`` command line: a thin layer over the library.

Heavy modules (numba, numpy, matplotlib) are imported inside the commands, so that
``ehakit --help`` answers at once. Errors and exit codes: :mod:`ehakit.cli_common`
(every command body is :func:`~ehakit.cli_common.guarded`); output folders:
:mod:`ehakit.outdir`; ``--set``: :mod:`ehakit.overrides`.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from ehakit.cli_common import (
    MAX_SEED,
    CliError,
    RigOption,
    guarded,
    print_warnings,
    progress_bar,
    set_interrupt_hint,
    typer_app,
)
from ehakit.overrides import SET_HELP, Settings, apply_settings, check_setting, parse_settings
from ehakit.params.presets import DEFAULT_RIG

__all__ = ["Settings", "app", "apply_settings", "check_setting", "main", "parse_settings"]

app = typer_app(
    name="ehakit",
    help="Simulate and control electro-hydrostatic actuators (Nguyen & Ahn 2023).\n\n"
    "Exit status: 0 ok, 1 a simulation diverged, 2 bad input (one `error:` line), "
    "3 internal error, 130 interrupted.",
)


def _version(value: bool) -> None:
    if value:
        from ehakit import __version__

        typer.echo(f"ehakit {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """The options before the command (``--version``)."""


# ---------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------


def _console(stderr: bool = False):
    """A rich console; output to a file or pipe gets 100 columns so tables are not cut."""
    from rich.console import Console

    con = Console(stderr=stderr, highlight=False)
    if not con.is_terminal and "COLUMNS" not in os.environ:
        con = Console(stderr=stderr, highlight=False, width=100)
    return con


GainsOption = Annotated[
    list[Path] | None,
    typer.Option(
        "--gains",
        metavar="FILE.toml",
        help="Controller settings from a gain file written by `ehakit tune` (repeatable).",
    ),
]


REPRODUCE_OUTPUTS = ("report.html", "results.json", "results.md", "logs", "figures")


@app.command()
@guarded
def reproduce(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Output directory for results.json, logs, figures.")
    ] = Path("results"),
    rig: RigOption = None,
    seed: Annotated[
        int, typer.Option(min=0, max=MAX_SEED, help="Seed of the sensor-noise stream.")
    ] = 0,
    gains: GainsOption = None,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace the files ehakit wrote in OUT (others are kept)."),
    ] = False,
    controllers: Annotated[
        str,
        typer.Option(
            "--controllers",
            metavar="NAME,...",
            help="Comma-separated controllers (registered names or path/to/file.py:Class); "
            "default: the paper's four.",
        ),
    ] = "esmobc,pid,pidvff,stw",
    csv: Annotated[
        bool, typer.Option("--csv", help="Per-run logs as CSV instead of Parquet.")
    ] = False,
    ensemble: Annotated[
        str,
        typer.Option(
            "--ensemble",
            metavar="NAME|FILE|none",
            help="The ensemble of rigs to compare over: a shipped one's name, a Parquet file "
            "(ehakit.evidence.save_ensemble) or none (the default rig only). Default: the "
            "shipped joint posterior, if installed.",
        ),
    ] = "paper-evidence",
) -> None:
    """Run the paper's comparison: 4 controllers x 3 scenarios (Tables 2-4, Figures 4-11),
    on the default rig and over an ensemble of rigs the paper's evidence allows.

    Prints what the evidence allows (the ensemble's summary), per scenario the weighted
    5-95 % band of Me, mu, sigma over the ensemble with the default rig's value and where
    the paper's value falls, the probability of each controller having the lowest index,
    then the default rig's tables (simulated beside the paper's, ratio sim/paper, max|u|,
    TV(u)), the warnings and the verdicts (the ensemble first).

    Writes OUT/report.html (self-contained), OUT/results.json (everything, the ensemble's
    provenance and every member's runs included), OUT/results.md, the default rig's logs
    OUT/logs/SCENARIO_CONTROLLER.parquet (.csv with --csv) and OUT/figures/*.png.

    A diverged run is reported (table and JSON) and the others go on.
    """
    _reproduce(out, rig, seed, gains, force, csv, controllers, ensemble)


def _reproduce(
    out: Path,
    rig_name: str | None,
    seed: int,
    gains: list[Path] | None,
    force: bool,
    csv: bool = False,
    controllers: str = "esmobc,pid,pidvff,stw",
    ensemble: str = "paper-evidence",
) -> None:
    from ehakit.jsonio import read_json
    from ehakit.outdir import MANIFEST, check_output

    check_output(out, "reproduce", force=force, planned=REPRODUCE_OUTPUTS)
    set_interrupt_hint(
        lambda: (
            f"{out} holds a partial run; the next `ehakit reproduce --out {out}` replaces "
            "it without --force"
            if (out / MANIFEST).is_file() and not read_json(out / MANIFEST).get("complete")
            else f"nothing in {out} was changed"
        )
    )

    import platform
    import threading
    from concurrent.futures import ThreadPoolExecutor

    from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn

    from ehakit.comparison import document as ens_doc
    from ehakit.comparison import report
    from ehakit.comparison.members import resolve_ensemble, run_ensemble
    from ehakit.comparison.readings import with_readings
    from ehakit.control import make_controller
    from ehakit.params.presets import load_readings, load_rig
    from ehakit.scenario import load_scenario, scenario_names
    from ehakit.sim.preflight import check_result, check_run
    from ehakit.sim.run import SimulationError, simulate
    from ehakit.tuning.gains import load_gains

    the_rig = load_rig(rig_name or DEFAULT_RIG)
    readings = load_readings(rig_name or DEFAULT_RIG)  # how the baselines' gains are read
    members, ensemble_name, no_ensemble = resolve_ensemble(ensemble, ens_doc.DEFAULT_ENSEMBLE)
    chosen: dict[str, Any] = {}
    for item in (c.strip() for c in controllers.split(",")):
        if not item:
            raise CliError(f"--controllers {controllers!r}: empty name in the list")
        ctrl = make_controller(item)
        if ctrl.name in chosen:
            raise CliError(f"--controllers: {ctrl.name!r} is listed twice")
        chosen[ctrl.name] = ctrl
    tuned = load_gains(*gains) if gains else {}  # after the plug-ins are registered
    fixed = frozenset(name for name in chosen if tuned.get(name) is not None)
    chosen = {name: tuned.get(name) or ctrl for name, ctrl in chosen.items()}
    on_rig = with_readings(chosen, readings, fixed)  # a --gains file wins over a reading
    scenarios = [load_scenario(name) for name in scenario_names()]
    out_con, err_con = _console(), _console(stderr=True)
    outcomes: list[report.Outcome] = []
    warnings: list[str] = []
    started = time.perf_counter()
    n_runs = len(scenarios) * len(chosen)
    # The ensemble runs on a background thread (its batch releases the GIL) while this one
    # simulates the default rig and draws its figures; ``stop`` ends it on an error/Ctrl-C.
    stop = threading.Event()
    with (
        progress_bar(
            "[progress.description]{task.description}",
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            console=err_con,
        ) as progress,
        ThreadPoolExecutor(max_workers=1) as background,
    ):
        try:
            pending = None
            if members is not None:
                task = progress.add_task(
                    f"simulating the ensemble ({len(members.members)} rigs)",
                    total=len(members.members),
                )
                pending = background.submit(
                    run_ensemble, members, chosen, scenarios, source=ensemble_name,
                    fixed=fixed, seed=seed, stop=stop,
                    progress=lambda done: progress.update(task, completed=done),
                )  # fmt: skip
            runs = progress.add_task("simulating the default rig", total=n_runs)
            for scenario in scenarios:
                for name, ctrl in on_rig.items():
                    progress.update(runs, description=f"simulating {scenario.name} / {name}")
                    case = f"{scenario.name}/{name}"
                    warnings += [f"{case}: {w}" for w in check_run(ctrl, scenario, the_rig)]
                    try:
                        result = simulate(ctrl, scenario, the_rig, seed=seed)
                        outcomes.append(report.Outcome(scenario, name, result=result))
                        warnings += [f"{case}: {w}" for w in check_result(result)]
                    except SimulationError as exc:
                        outcomes.append(report.Outcome(scenario, name, failure=exc))
                    progress.advance(runs)
            sim_seconds = time.perf_counter() - started
            document = _write_reproduce(
                out, force, csv, outcomes, the_rig, seed, scenarios, progress, pending,
                provenance={
                    "command": " ".join(["ehakit", *sys.argv[1:]])
                    if sys.argv else "ehakit reproduce",
                    "rig": the_rig.name, "readings": readings,
                    "gains": [str(g) for g in gains or []], "ensemble": ensemble_name or None,
                    "logs": "csv" if csv else "parquet", "python": platform.python_version(),
                    "platform": platform.platform(),
                    "seconds": {"simulation": sim_seconds, "started": started},
                },
                warnings=warnings, no_ensemble=no_ensemble,
            )  # fmt: skip
        except BaseException:
            stop.set()  # the background ensemble stops within one batch chunk
            raise

    section = document["ensemble"]
    if section.get("members"):
        out_con.print(f"What the evidence allows (ensemble {section['name']}, "
                      f"{section['members']} rigs):")  # fmt: skip
        for sentence in section["summary"] or ["(the ensemble carries no summary)"]:
            out_con.print(f"  {sentence}", highlight=False, markup=False)
        out_con.print()
        for scenario in scenarios:
            out_con.print(ens_doc.band_table(scenario, section, the_rig.name))
            out_con.print()
        out_con.print(ens_doc.ranking_table(section))
        out_con.print()
    else:
        out_con.print(f"No ensemble: {section['reason']}.")
        out_con.print()
    for scenario in scenarios:
        rows = [oc for oc in outcomes if oc.scenario.name == scenario.name]
        out_con.print(report.comparison_table(scenario, rows, the_rig.name))
        out_con.print()
    print_warnings(warnings + (ens_doc.warning_lines(section) if section.get("members") else []))
    if section.get("members"):
        for name in section["ranking"]:
            out_con.print(ens_doc.ensemble_verdict_line(name, section), markup=False)
    for name, verdict in document["verdicts"].items():
        out_con.print(f"default rig, {report.verdict_line(name, verdict)}", markup=False)
    diverged = [f"{oc.scenario.name}/{oc.controller}" for oc in outcomes if oc.diverged]
    if diverged:
        out_con.print(f"diverged: {', '.join(diverged)} (see results.json)", style="red")
    total = time.perf_counter() - started
    seconds = document["provenance"]["seconds"]
    over = f", ensemble {seconds['ensemble']:.1f} s" if section.get("members") else ""
    out_con.print(
        f"wrote {out}/report.html, results.json, results.md, {out}/logs/ "
        f"({document['provenance']['logs']}), {out}/figures/ (simulation of the default rig "
        f"{seconds['simulation']:.1f} s{over}, total {total:.1f} s)"
    )


def _write_reproduce(
    out, force, csv, outcomes, the_rig, seed, scenarios, progress, pending, provenance,
    warnings, no_ensemble,
):  # fmt: skip
    """Write reproduce's folder: the default rig's logs and figures (while the ensemble's
    runs, ``pending``, go on in the background), then, once they are done, the ensemble's
    part, figures, results.json, results.md and report.html. Returns the document."""
    from ehakit.comparison import document as ens_doc
    from ehakit.comparison import report, report_html
    from ehakit.comparison.figures import write_ensemble_figures
    from ehakit.outdir import output_folder, write_text

    started = provenance["seconds"].pop("started")
    with output_folder(out, "reproduce", force=force, planned=REPRODUCE_OUTPUTS) as folder:
        logs = folder.path("logs/x").parent
        writing = progress.add_task("writing logs", total=len(outcomes))
        for oc in outcomes:
            if oc.result is not None:
                path = logs / f"{oc.scenario.name}_{oc.controller}.{provenance['logs']}"
                (oc.result.to_csv if csv else oc.result.to_parquet)(path)
            progress.advance(writing)
        document = report.results_document(outcomes, the_rig, seed, provenance)
        document["warnings"] = warnings
        n_figures = len(report.FIGURES) + (1 + len(scenarios) if pending is not None else 0)
        drawing = progress.add_task("drawing figures", total=n_figures)
        paths = report.write_figures(outcomes, out / "figures", lambda _: progress.advance(drawing))
        figures = [(p, report.figure_caption(p.stem, document)) for p in paths]
        ensemble_runs = pending.result() if pending is not None else None
        if ensemble_runs is None:
            document["ensemble"] = ens_doc.no_ensemble_section(no_ensemble)
        else:
            document["ensemble"] = ens_doc.ensemble_section(
                ensemble_runs, scenarios, document["scenarios"]
            )
            grid = {(oc.scenario.name, oc.controller): oc.result for oc in outcomes}
            figures = write_ensemble_figures(
                ensemble_runs, document["ensemble"], out / "figures", grid, scenarios,
                on_figure=lambda _: progress.advance(drawing),
            ) + figures  # fmt: skip
        seconds = document["provenance"]["seconds"]
        seconds["ensemble"] = ensemble_runs.seconds if ensemble_runs is not None else 0.0
        seconds["total"] = time.perf_counter() - started  # up to the report itself
        report.dump_json(document, out / "results.json")
        write_text(
            out / "results.md",
            report.results_markdown(document)
            + "\n"
            + ens_doc.ensemble_markdown(document["ensemble"]),
        )
        numbers = {s.name: s.paper_table for s in scenarios}
        report_html.write_report(document, figures, out / "report.html", numbers)
    return document


@app.command()
@guarded
def simulate(
    controller: Annotated[
        str,
        typer.Option(
            "--controller",
            "-c",
            help="esmobc, pid, pidvff, stw, a plug-in name (ehakit list) or "
            "path/to/file.py:ClassName.",
        ),
    ],
    scenario: Annotated[
        str,
        typer.Option(
            "--scenario", "-s", help="slow-light, slow-heavy, fast-light, or a scenario TOML."
        ),
    ],
    rig: RigOption = None,
    settings: Annotated[
        list[str] | None, typer.Option("--set", metavar="KEY=VALUE", help=SET_HELP)
    ] = None,
    seed: Annotated[
        int, typer.Option(min=0, max=MAX_SEED, help="Seed of the sensor-noise stream.")
    ] = 0,
    gains: GainsOption = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print the indexes as JSON.")] = False,
    csv: Annotated[
        Path | None, typer.Option("--csv", help="Write the full time-series log to this CSV.")
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Overwrite the --csv file if it exists.")
    ] = False,
) -> None:
    """Simulate one closed-loop run and print its indexes (Me, mu, sigma beside the paper's).

    Example: ehakit simulate -c esmobc -s fast-light --set controller.k1=90 --json

    Exit status: 0 ok, 1 the run diverged, 2 bad input.
    """
    _simulate(controller, scenario, rig, settings, seed, gains, as_json, csv, force)


def _simulate(
    controller: str,
    scenario: str,
    rig_name: str | None,
    items: list[str] | None,
    seed: int,
    gains: list[Path] | None,
    as_json: bool,
    csv: Path | None,
    force: bool,
) -> None:
    parsed = parse_settings(items)
    if csv is not None:
        _check_csv(csv, force)

    from ehakit import __version__
    from ehakit.comparison import report
    from ehakit.control import make_controller
    from ehakit.evidence.ensemble import apply_readings
    from ehakit.params.presets import load_readings, load_rig
    from ehakit.scenario import load_scenario
    from ehakit.sim.preflight import check_result, check_run
    from ehakit.sim.run import SimulationError
    from ehakit.sim.run import simulate as run

    if gains:
        from ehakit.tuning.gains import controller_from_gains

        base = controller_from_gains(controller, *gains)
    else:
        base = make_controller(controller)
    the_rig = load_rig(rig_name or DEFAULT_RIG)
    # A calibrated rig says how the baselines' gains are read on it; a gain file or
    # --set controller.gain_units wins.
    readings = {} if gains else load_readings(rig_name or DEFAULT_RIG)
    the_rig, ctrl, scen = apply_settings(
        parsed, the_rig, apply_readings(base, readings), load_scenario(scenario)
    )
    head = {
        "version": __version__,
        "controller": ctrl.name,
        "scenario": scen.name,
        "rig": the_rig.name,
        "gain_units": getattr(ctrl, "gain_units", None),
        "seed": seed,
        "settings": {item.partition("=")[0]: item.partition("=")[2] for item in items or []},
    }
    warnings = check_run(ctrl, scen, the_rig)
    try:
        result = run(ctrl, scen, the_rig, seed=seed)
    except SimulationError as exc:
        if as_json:
            doc = {**head, "diverged": True, "diverged_at_s": exc.time, "divergence": str(exc),
                   "warnings": warnings}  # fmt: skip
            print(report.dump_json(doc), end="")
        print_warnings(warnings)
        raise
    warnings += check_result(result)
    print_warnings(warnings)
    metrics = result.metrics()
    if csv is not None:
        result.to_csv(csv)
    if as_json:
        doc = {
            **head,
            "diverged": False,
            "metrics": metrics,
            "paper": report.paper_values(scen, ctrl.name),
            "metadata": result.metadata(),
            "warnings": warnings,
        }
        print(report.dump_json(doc), end="")
        return
    con = _console()
    con.print(report.metrics_table(result, the_rig.name))
    if csv is not None:
        con.print(f"wrote {csv}")


def _check_csv(csv: Path, force: bool) -> None:
    """--csv FILE: a new file in an existing folder, or (``force``) an ehakit log to replace."""
    from ehakit.outdir import check_output_file
    from ehakit.sim.kernel import FULL_COLUMNS

    check_output_file(
        csv, "--csv", force=force, first_line=f"{FULL_COLUMNS[0]} [", what="an ehakit log"
    )


@app.command("list")
@guarded
def list_(
    params: Annotated[
        bool,
        typer.Option("--params", help="Also print every parameter: unit, range, default, reason."),
    ] = False,
    plugins: Annotated[
        list[str] | None,
        typer.Option(
            "--controller",
            "-c",
            metavar="FILE.py:CLASS",
            help="Also load and list this controller file (repeatable).",
        ),
    ] = None,
) -> None:
    """List the controllers (with their gains), scenarios and rig presets."""
    _list(params, plugins or [])


def _gains(obj: Any) -> str:
    parts = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.name == "u_limit" or dataclasses.is_dataclass(value):
            continue
        parts.append(f"{f.name}={value:g}" if isinstance(value, float) else f"{f.name}={value}")
    return ", ".join(parts)


def _declared(cls) -> str:
    """What a controller class declares, in a few words (ehakit list)."""
    parts = [f"memory {cls.memory_size}", f"observer {cls.uses_observer or '-'}"]
    if getattr(cls, "python", False):
        parts.append("plain Python")
    if cls.simulator_only:
        parts.append("simulator only")
    if not cls.linearizable:
        parts.append("not linearisable")
    if getattr(cls, "search_space", None) is None:
        parts.append("not tunable")
    return ", ".join(parts)


def _list(params: bool, plugins: list[str] | None = None) -> None:
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    from ehakit.control import controller_class, controller_names, registry
    from ehakit.params.presets import load_rig, preset_names
    from ehakit.scenario import load_scenario, scenario_names

    for spec_ in plugins or []:
        controller_class(spec_)
    con = _console()
    table = Table(title="Controllers (ehakit simulate --controller NAME)", box=box.SIMPLE_HEAD)
    table.add_column("name", no_wrap=True)
    table.add_column("description")
    table.add_column("declares")
    table.add_column("gains (override with --set controller.NAME=VALUE)")
    for name in controller_names():
        cls = controller_class(name)
        table.add_row(name, escape(cls.help()), _declared(cls), escape(_gains(cls())))
    con.print(table)
    for name, message in registry.BROKEN.items():
        _console(stderr=True).print(f"warning: plug-in {name!r} is unusable: {escape(message)}")

    table = Table(title="Scenarios (--scenario NAME)", box=box.SIMPLE_HEAD)
    for col in ("name", "description", "reference x1d(t)", "load", "run / window"):
        table.add_column(col)
    for name in scenario_names():
        s = load_scenario(name)
        r = s.reference
        ref = (
            f"{r.amplitude_deg:g}° sin(2π·{r.frequency_hz:g} t {r.phase:+.3g}) + {r.offset_deg:g}°"
        )
        table.add_row(
            name,
            escape(s.description),
            ref,
            f"{s.load_mass:g} kg",
            f"{s.duration:g} s / {s.eval_window:g} s",
        )
    con.print(table)

    table = Table(title="Rig presets (--rig / --plant NAME, or a TOML file)", box=box.SIMPLE_HEAD)
    table.add_column("name", no_wrap=True)
    table.add_column("description")
    for name in preset_names():
        label = f"{name} (default)" if name == DEFAULT_RIG else name
        table.add_row(label, escape(" ".join(load_rig(name).description.split())))
    con.print(table)

    if params:
        _print_params(con)


def _print_params(con) -> None:
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    from ehakit.control import CONTROLLERS, controller_names
    from ehakit.observers.esmo import ESMO
    from ehakit.params.rig import ModelParams, PlantParams, SensorParams, TimingParams
    from ehakit.params.spec import field_table
    from ehakit.reference import Sine
    from ehakit.scenario import Scenario

    groups: list[tuple[str, type]] = [
        ("plant.NAME", PlantParams),
        ("sensor.NAME", SensorParams),
        ("timing.NAME", TimingParams),
        ("controller.model.NAME (the controller's nominal model)", ModelParams),
        ("controller.observer.NAME (the ESMO)", ESMO),
        *[(f"controller.NAME for {name}", CONTROLLERS[name]) for name in controller_names()],
        ("scenario.NAME", Scenario),
        ("scenario.reference.NAME", Sine),
    ]
    for title, cls in groups:
        table = Table(
            title=title,
            caption="default: the built-in value; a rig preset may set another",
            box=box.SIMPLE_HEAD,
            title_justify="left",
        )
        for col in ("name", "default", "allowed", "meaning"):
            table.add_column(col, no_wrap=col != "meaning")
        for row in field_table(cls):
            table.add_row(
                row["name"], f"{row['default']:g}", escape(row["range"]), escape(row["doc"])
            )
        con.print(table)


def _register_subsystems() -> None:
    """Commands that live with their subsystem; each module imports its heavy parts lazily."""
    from ehakit.analysis.cli import analyze_command
    from ehakit.evidence.cli import calibrate_command
    from ehakit.ident.cli import excite_command, identify_command
    from ehakit.runtime.cli import rig_app, run_command
    from ehakit.study.cli import montecarlo_command, sweep_command
    from ehakit.tuning.cli import tune_command

    app.command("analyze")(analyze_command)
    app.command("montecarlo")(montecarlo_command)
    app.command("sweep")(sweep_command)
    app.command("tune")(tune_command)
    app.command("calibrate")(calibrate_command)
    app.add_typer(rig_app, name="rig")
    app.command("run")(run_command)
    app.command("identify")(identify_command)
    app.command("excite")(excite_command)


_register_subsystems()


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``ehakit`` console script (exit codes: :mod:`ehakit.cli_common`).

    Usage errors (unknown option, missing argument) also end as one ``error: ...`` line.
    """
    from ehakit.cli_common import record_command_line

    args = sys.argv[1:] if argv is None else list(argv)
    record_command_line(args)
    try:
        _main(args, argv)
    finally:  # a later invocation in the same process (a notebook, a test) starts clean
        record_command_line(None)


def _main(args: list[str], argv: list[str] | None) -> None:
    from ehakit.cli_common import EXIT_INTERRUPTED, fail

    if args and not {"-h", "--help", "--version"} & set(args):
        # A command that computes: load numpy and numba here, at a shallow call depth.
        # Imported inside the command, ~40 frames deep in typer, CPython 3.11 allocated and
        # freed its 16-KiB frame-stack chunk some 12 000 times while numba's modules were
        # executed (strace: 12 694 mmap calls against 988), 0.05-0.1 s of system time.
        import ehakit._jit  # noqa: F401
    for i, a in enumerate(args):  # `--out $UNSET` would mean the current folder
        opt, eq, value = a.partition("=")
        if a == "" or (eq and opt.startswith("--") and not value):
            where = f"after {args[i - 1]}" if a == "" and i else f"in {a!r}" if a else ""
            fail(f"empty argument {where}".strip() + " (an unset shell variable?)")
            sys.exit(2)
    try:
        code = app(args=argv, prog_name="ehakit", standalone_mode=False)
    except typer.TyperException as exc:  # click's usage errors (typer vendors click)
        if type(exc).__name__ == "NoArgsIsHelpError":
            exc.show()
            sys.exit(0)
        ctx = getattr(exc, "ctx", None)
        where = f" (see `{ctx.command_path} --help`)" if ctx is not None else ""
        fail(f"{exc.format_message()}{where}", exc.exit_code)
        sys.exit(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        fail("interrupted", EXIT_INTERRUPTED)
        sys.exit(EXIT_INTERRUPTED)
    sys.exit(code if isinstance(code, int) else 0)


def console() -> None:
    """The ``ehakit`` console script: :func:`main`, then a prompt exit.

    After the command has finished (its files closed, its output flushed), the
    interpreter's teardown of the loaded compiled code costs about 0.25 s of CPU on every
    run (measured on ``simulate``: 1.42 s against 1.10 s with a prompt exit); the exit
    handlers still run and the standard streams are flushed before the process ends with
    the command's status. ehakit closes every file it writes before that; a plug-in that
    keeps a file open in a global is not flushed (close it). Called from Python, use
    :func:`main`.
    """
    import atexit

    try:
        main()
        code = 0
    except SystemExit as exc:
        code = exc.code
    if not isinstance(code, int):
        if code is not None:
            print(code, file=sys.stderr)
        code = 0 if code is None else 1
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more to say
            code = code or 1
    os._exit(code)


if __name__ == "__main__":
    console()
