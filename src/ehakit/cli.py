"""The ``ehakit`` command line: a thin layer over the library.

Heavy modules (numba, numpy, matplotlib) are imported inside the commands, so that
``ehakit --help`` answers at once. Every expected failure prints ``error: <message>`` on
stderr and exits non-zero: 2 for bad input or a refused overwrite, 1 for a diverged
``simulate`` run, 3 for an unexpected internal error (``EHAKIT_DEBUG=1`` shows its
traceback).
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any

import typer

from ehakit.cli_common import (
    EXIT_BAD_INPUT,
    EXIT_DIVERGED,
    EXIT_INTERNAL,
    RigOption,
    fail,
)
from ehakit.params.presets import DEFAULT_RIG
from ehakit.params.spec import ParameterError

app = typer.Typer(
    name="ehakit",
    help="Simulate and control electro-hydrostatic actuators (Nguyen & Ahn 2023).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)


class CliError(Exception):
    """A failure the user can fix; ``code`` is the exit status."""

    def __init__(self, message: str, code: int = EXIT_BAD_INPUT):
        super().__init__(message)
        self.code = code


def _run_guarded(body: Callable[[], None]) -> None:
    """Run a command body, turning every failure into ``error: ...`` and an exit code."""
    try:
        body()
    except typer.Exit:
        raise
    except CliError as exc:
        raise fail(str(exc), exc.code) from None
    except (ParameterError, FileExistsError, FileNotFoundError) as exc:
        raise fail(str(exc), EXIT_BAD_INPUT) from None
    except Exception as exc:
        sim = sys.modules.get("ehakit.sim.run")
        if sim is not None and isinstance(exc, sim.SimulationError):
            raise fail(str(exc), EXIT_DIVERGED) from None
        if isinstance(exc, (ValueError, TypeError, OSError)):
            raise fail(str(exc), EXIT_BAD_INPUT) from None
        if os.environ.get("EHAKIT_DEBUG"):
            raise
        raise fail(
            f"internal error ({type(exc).__name__}: {exc}); "
            "set EHAKIT_DEBUG=1 to see the traceback",
            EXIT_INTERNAL,
        ) from None


# ---------------------------------------------------------------------------------------
# --set key=value
# ---------------------------------------------------------------------------------------

RIG_SECTIONS = ("plant", "sensor", "timing")
SET_HELP = (
    "Override one parameter, KEY=VALUE; repeatable. Keys: plant.NAME, sensor.NAME, "
    "timing.NAME (the rig); controller.NAME, controller.observer.NAME, controller.model.NAME; "
    "scenario.NAME, scenario.reference.NAME. `ehakit list --params` shows them all."
)


@dataclasses.dataclass
class Settings:
    """``--set`` overrides sorted by target, with the dotted key left for each target."""

    rig: dict[str, Any] = dataclasses.field(default_factory=dict)
    controller: dict[str, Any] = dataclasses.field(default_factory=dict)
    scenario: dict[str, Any] = dataclasses.field(default_factory=dict)


def parse_settings(items: list[str] | None) -> Settings:
    """Split ``["plant.Af=12", "controller.k1=90"]`` by target; values via ``spec.coerce``."""
    from ehakit.params.spec import coerce

    out = Settings()
    for item in items or []:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key or not text.strip():
            raise CliError(f"malformed --set {item!r}: expected KEY=VALUE, e.g. plant.Af=12")
        head, _, rest = key.partition(".")
        if not rest:
            raise CliError(
                f"--set key {key!r} names no parameter: use plant.NAME, sensor.NAME, "
                "timing.NAME, controller.NAME or scenario.NAME"
            )
        value = coerce(text)
        if head in RIG_SECTIONS:
            if key == "plant.mass":
                raise CliError(
                    "plant.mass is replaced by the scenario's load: use scenario.load_mass"
                )
            out.rig[key] = value
        elif head == "controller":
            out.controller[rest] = value
        elif head == "scenario":
            out.scenario[rest] = value
        else:
            raise CliError(
                f"unknown --set key {key!r}: it must start with plant., sensor., timing., "
                "controller. or scenario."
            )
    return out


def check_setting(root: Any, path: str, value: Any, label: str) -> None:
    """Refuse a value that would replace a group (``controller.observer=3``) or change type.

    Unknown names are left to the library, whose message lists the known ones.
    """
    obj = root
    for part in path.split("."):
        if not dataclasses.is_dataclass(obj) or part not in {
            f.name for f in dataclasses.fields(obj)
        }:
            return
        obj = getattr(obj, part)
    if dataclasses.is_dataclass(obj) or isinstance(obj, dict):
        raise CliError(f"{label} is a group of parameters; set {label}.NAME instead")
    if isinstance(obj, bool) and not isinstance(value, bool):
        raise CliError(f"{label} must be true or false, got {value!r}")
    if isinstance(obj, str) and not isinstance(value, str):
        raise CliError(f"{label} must be text, got {value!r}")


def apply_settings(settings: Settings, rig, controller, scenario):
    """Return (rig, controller, scenario) with the overrides applied and validated."""
    for key, value in settings.rig.items():
        check_setting(rig, key, value, key)
    for key, value in settings.controller.items():
        check_setting(controller, key, value, f"controller.{key}")
    for key, value in settings.scenario.items():
        check_setting(scenario, key, value, f"scenario.{key}")
    if settings.rig:
        rig = rig.with_overrides(settings.rig)
    if settings.controller:
        controller = controller.with_overrides(settings.controller)
    if settings.scenario:
        scenario = scenario.with_overrides(settings.scenario)
    return rig, controller, scenario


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


@app.command()
def reproduce(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Output directory for results.json, logs, figures.")
    ] = Path("results"),
    rig: RigOption = None,
    seed: Annotated[int, typer.Option(help="Seed of the sensor-noise stream.")] = 0,
    gains: GainsOption = None,
    force: Annotated[
        bool, typer.Option("--force", help="Write into OUT even if it is not empty.")
    ] = False,
    csv: Annotated[
        bool, typer.Option("--csv", help="Per-run logs as CSV instead of Parquet.")
    ] = False,
) -> None:
    """Run the paper's comparison: 4 controllers x 3 scenarios (Tables 2-4, Figures 4-11).

    Prints one table per scenario: simulated Me, mu, sigma beside the paper's and the ratio
    sim/paper, max|u|, TV(u); then one verdict line per scenario.

    Writes OUT/report.html (self-contained: tables, verdicts, warnings, figures, provenance),
    OUT/results.json, OUT/results.md, OUT/logs/SCENARIO_CONTROLLER.parquet (.csv with --csv)
    and OUT/figures/fig4..fig11.png.

    A diverged run is reported (table and JSON) and the others go on.
    """
    _run_guarded(lambda: _reproduce(out, rig, seed, gains, force, csv))


def _reproduce(
    out: Path, rig_name: str | None, seed: int, gains: list[Path] | None, force: bool,
    csv: bool = False,
) -> None:  # fmt: skip
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise CliError(f"--out {out} exists and is not empty; use --force to write into it")

    import platform

    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from ehakit import report, report_html
    from ehakit.control import CONTROLLERS, make_controller
    from ehakit.params.presets import load_rig
    from ehakit.scenario import load_scenario, scenario_names
    from ehakit.sim.run import SimulationError, simulate
    from ehakit.tuning.gains import load_gains

    the_rig = load_rig(rig_name or DEFAULT_RIG)
    tuned = load_gains(*gains) if gains else {}
    scenarios = [load_scenario(name) for name in scenario_names()]
    out_con, err_con = _console(), _console(stderr=True)
    outcomes: list[report.Outcome] = []
    started = time.perf_counter()
    n_runs = len(scenarios) * len(CONTROLLERS)
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err_con,
    ) as progress:
        runs = progress.add_task("simulating", total=n_runs)
        for scenario in scenarios:
            for name in CONTROLLERS:
                progress.update(runs, description=f"simulating {scenario.name} / {name}")
                try:
                    ctrl = tuned.get(name) or make_controller(name)
                    result = simulate(ctrl, scenario, the_rig, seed=seed)
                    outcomes.append(report.Outcome(scenario, name, result=result))
                except SimulationError as exc:
                    outcomes.append(report.Outcome(scenario, name, failure=exc))
                progress.advance(runs)
        sim_seconds = time.perf_counter() - started

        out.mkdir(parents=True, exist_ok=True)
        logs = out / "logs"
        logs.mkdir(exist_ok=True)
        writing = progress.add_task("writing logs", total=len(outcomes))
        suffix = "csv" if csv else "parquet"
        for oc in outcomes:
            if oc.result is not None:
                path = logs / f"{oc.scenario.name}_{oc.controller}.{suffix}"
                (oc.result.to_csv if csv else oc.result.to_parquet)(path)
            progress.advance(writing)
        drawing = progress.add_task("drawing figures", total=len(report.FIGURES))
        figures = report.write_figures(
            outcomes, out / "figures", lambda _: progress.advance(drawing)
        )
        provenance = {
            "command": " ".join(["ehakit", *sys.argv[1:]]) if sys.argv else "ehakit reproduce",
            "rig": the_rig.name,
            "gains": [str(g) for g in gains or []],
            "logs": suffix,
            "python": platform.python_version(),
            "platform": platform.platform(),
            "seconds": {
                "simulation": sim_seconds,
                "total": time.perf_counter() - started,  # up to the report itself
            },
        }
        document = report.results_document(outcomes, the_rig, seed, provenance)
        report.dump_json(document, out / "results.json")
        (out / "results.md").write_text(report.results_markdown(document))
        captions = [(p, report.FIGURE_CAPTIONS.get(p.stem, p.stem)) for p in figures]
        numbers = {s.name: s.paper_table for s in scenarios}
        report_html.write_report(document, captions, out / "report.html", numbers)

    for scenario in scenarios:
        rows = [oc for oc in outcomes if oc.scenario.name == scenario.name]
        out_con.print(report.comparison_table(scenario, rows, the_rig.name))
        out_con.print()
    for name, verdict in document["verdicts"].items():
        out_con.print(report.verdict_line(name, verdict))
    diverged = [f"{oc.scenario.name}/{oc.controller}" for oc in outcomes if oc.diverged]
    if diverged:
        out_con.print(f"diverged: {', '.join(diverged)} (see results.json)", style="red")
    total = time.perf_counter() - started
    out_con.print(
        f"wrote {out}/report.html, results.json, results.md, {out}/logs/ ({suffix}), "
        f"{out}/figures/ (simulation {sim_seconds:.1f} s, total {total:.1f} s)"
    )


@app.command()
def simulate(
    controller: Annotated[
        str, typer.Option("--controller", "-c", help="esmobc, pid, pidvff or stw.")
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
    seed: Annotated[int, typer.Option(help="Seed of the sensor-noise stream.")] = 0,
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
    _run_guarded(
        lambda: _simulate(controller, scenario, rig, settings, seed, gains, as_json, csv, force)
    )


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
        if csv.exists() and not force:
            raise CliError(f"--csv {csv} exists; use --force to overwrite it")
        if not csv.parent.is_dir():
            raise CliError(f"--csv {csv}: directory {csv.parent} does not exist")

    from ehakit import __version__, report
    from ehakit.control import make_controller
    from ehakit.params.presets import load_rig
    from ehakit.scenario import load_scenario
    from ehakit.sim.run import SimulationError
    from ehakit.sim.run import simulate as run
    from ehakit.tuning.gains import controller_from_gains

    base = controller_from_gains(controller, *gains) if gains else make_controller(controller)
    the_rig, ctrl, scen = apply_settings(
        parsed,
        load_rig(rig_name or DEFAULT_RIG),
        base,
        load_scenario(scenario),
    )
    head = {
        "version": __version__,
        "controller": ctrl.name,
        "scenario": scen.name,
        "rig": the_rig.name,
        "seed": seed,
        "settings": {item.partition("=")[0]: item.partition("=")[2] for item in items or []},
    }
    try:
        result = run(ctrl, scen, the_rig, seed=seed)
    except SimulationError as exc:
        if as_json:
            doc = {**head, "diverged": True, "diverged_at_s": exc.time, "divergence": str(exc)}
            print(report.dump_json(doc), end="")
        raise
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
        }
        print(report.dump_json(doc), end="")
        return
    con = _console()
    con.print(report.metrics_table(result, the_rig.name))
    if csv is not None:
        con.print(f"wrote {csv}")


@app.command("list")
def list_(
    params: Annotated[
        bool,
        typer.Option("--params", help="Also print every parameter: unit, range, default, reason."),
    ] = False,
) -> None:
    """List the controllers (with their gains), scenarios and rig presets."""
    _run_guarded(lambda: _list(params))


def _gains(obj: Any) -> str:
    parts = []
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.name == "u_limit" or dataclasses.is_dataclass(value):
            continue
        parts.append(f"{f.name}={value:g}" if isinstance(value, float) else f"{f.name}={value}")
    return ", ".join(parts)


def _list(params: bool) -> None:
    from rich import box
    from rich.markup import escape
    from rich.table import Table

    from ehakit.control import CONTROLLERS
    from ehakit.params.presets import load_rig, preset_names
    from ehakit.scenario import load_scenario, scenario_names

    con = _console()
    table = Table(title="Controllers (ehakit simulate --controller NAME)", box=box.SIMPLE_HEAD)
    table.add_column("name", no_wrap=True)
    table.add_column("description")
    table.add_column("gains (override with --set controller.NAME=VALUE)")
    for name, cls in CONTROLLERS.items():
        ctrl = cls()
        doc = escape((cls.__doc__ or "").strip().splitlines()[0])
        table.add_row(name, doc, escape(_gains(ctrl)))
    con.print(table)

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

    from ehakit.control import CONTROLLERS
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
        *[(f"controller.NAME for {name}", cls) for name, cls in CONTROLLERS.items()],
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
    from ehakit.calibration.cli import calibrate_command
    from ehakit.ident.cli import excite_command, identify_command
    from ehakit.study.cli import montecarlo_command, sweep_command
    from ehakit.tuning.cli import tune_command

    app.command("analyze")(analyze_command)
    app.command("montecarlo")(montecarlo_command)
    app.command("sweep")(sweep_command)
    app.command("tune")(tune_command)
    app.command("calibrate")(calibrate_command)
    app.command("identify")(identify_command)
    app.command("excite")(excite_command)


_register_subsystems()


def main() -> None:
    """Entry point of the ``ehakit`` console script."""
    app()


if __name__ == "__main__":
    main()
