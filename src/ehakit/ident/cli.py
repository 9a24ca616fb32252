"""The ``ehakit identify`` and ``ehakit excite`` commands (registered by ``ehakit.cli``)."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from ehakit.cli_common import RigOption, error_exit
from ehakit.params.presets import DEFAULT_RIG


def identify_command(
    logs: Annotated[
        list[Path],
        typer.Argument(
            help="Logs: ehakit CSV (simulate --csv), runtime log.parquet (file or directory), "
            "or a CSV with columns t, u, y [, p1, p2].",
            show_default=False,
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Output directory.")],
    holdout: Annotated[
        list[Path] | None,
        typer.Option("--holdout", help="Log to predict with the identified rig (repeatable)."),
    ] = None,
    params: Annotated[
        str | None,
        typer.Option(
            "--params",
            metavar="NAME,...",
            help="Plant parameters to identify. Default: Ct, Ba, Af, tau2, air_fraction, Dp, "
            "motor_time_constant, driver_deadband, Ja. Also: tau1, beta.",
        ),
    ] = None,
    base: Annotated[
        str | None,
        typer.Option(
            "--base", metavar="PRESET|FILE", help=f"Rig to start from. Default: {DEFAULT_RIG}."
        ),
    ] = None,
    load_mass: Annotated[
        float | None,
        typer.Option("--load-mass", help="Hanging load during the logs [kg]. Default: base rig's."),
    ] = None,
    segment: Annotated[
        float, typer.Option("--segment", help="Multiple-shooting segment length [s].")
    ] = 0.2,
    time_unit: Annotated[
        str | None, typer.Option("--time-unit", help="s, ms or us (columns without a unit).")
    ] = None,
    angle_unit: Annotated[
        str | None, typer.Option("--angle-unit", help="rad or deg (columns without a unit).")
    ] = None,
    command_unit: Annotated[
        str | None, typer.Option("--command-unit", help="rad/s, rpm or deg/s.")
    ] = None,
    pressure_unit: Annotated[
        str | None,
        typer.Option("--pressure-unit", help="Pa, kPa, bar or MPa (absolute; 'bar g': gauge)."),
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", help="Threads for the replays (default: all cores).")
    ] = None,
    search: Annotated[
        bool,
        typer.Option(
            "--search/--no-search",
            help="Global stage before the local search (off: start at the base rig).",
        ),
    ] = True,
    force: Annotated[
        bool, typer.Option("--force", help="Replace the files an earlier identify wrote in OUT.")
    ] = False,
) -> None:
    """Identify the truth-plant parameters of your rig from its logs (grey-box output error).

    Writes OUT/identified.toml (a rig file for --rig), OUT/identification.json,
    OUT/report.md and figures. Parameters the logs cannot determine are flagged and keep
    the base rig's values; a model that does not explain the logs is warned about.
    """
    with error_exit():
        _identify(
            logs, out, holdout or [], params, base, load_mass, segment, time_unit,
            angle_unit, command_unit, pressure_unit, workers, search, force,
        )  # fmt: skip


def _identify(
    logs, out, holdout, params, base, load_mass, segment, time_unit, angle_unit, command_unit,
    pressure_unit, workers, search, force,
) -> None:  # fmt: skip
    from ehakit.ident import report
    from ehakit.ident.logs import ANGLE_UNITS, COMMAND_UNITS, TIME_UNITS, Units, read_log
    from ehakit.ident.pipeline import identify
    from ehakit.ident.space import parse_params
    from ehakit.outdir import check_output, output_folder
    from ehakit.params.presets import load_rig
    from ehakit.params.spec import ParameterError

    if time_unit is not None and time_unit not in TIME_UNITS:
        raise ParameterError(f"--time-unit {time_unit!r}: use s, ms or us")
    if angle_unit is not None and angle_unit not in ANGLE_UNITS:
        raise ParameterError(f"--angle-unit {angle_unit!r}: use {', '.join(ANGLE_UNITS)}")
    if command_unit is not None and command_unit not in COMMAND_UNITS:
        raise ParameterError(f"--command-unit {command_unit!r}: use {', '.join(COMMAND_UNITS)}")
    if not segment > 0:
        raise ParameterError(f"--segment must be > 0 s, got {segment:g}")
    if load_mass is not None and not 0 <= load_mass <= 1e3:
        raise ParameterError(f"--load-mass {load_mass:g} out of range; allowed [0, 1000] kg")
    if workers is not None and workers < 1:
        raise ParameterError("--workers must be >= 1")
    chosen = parse_params(params)
    check_output(out, "identify", force=force, planned=report.FILES)  # before any work
    rig = load_rig(base or DEFAULT_RIG)
    units = Units(angle=angle_unit, command=command_unit, pressure=pressure_unit, time=time_unit)
    fit_logs = [read_log(p, units) for p in logs]
    hold_logs = [read_log(p, units) for p in holdout]

    def say(text: str) -> None:
        print(text, file=sys.stderr)

    ident = identify(
        fit_logs, rig, chosen, hold_logs, segment, load_mass, workers, say, search=search
    )
    with output_folder(out, "identify", force=force, planned=report.FILES):
        report.write_all(ident, out)
    _print_summary(ident, out)


def _print_summary(ident, out: Path) -> None:
    from rich.console import Console

    from ehakit.ident.report import combination_text, interval_text
    from ehakit.render import Table, number

    con = Console(highlight=False, width=None if sys.stdout.isatty() else 110)
    table = Table(
        ["parameter", "value", "95 % (noise)", "95 % (robust)", "identifiable", "unit"],
        caption=f"identified parameters ({ident.seconds:.1f} s)",
    )
    for r in ident.params:
        table.add(
            r.name + (" (of the log)" if r.where != "plant" else ""),
            number(r.value),
            interval_text(r.ci95, ".3g"),
            interval_text(r.ci95_robust, ".3g"),
            "yes" if r.identifiable else "NO (base value kept)",
            r.unit,
        )
    con.print(table.to_rich())
    for c in ident.combinations:
        con.print(
            f"determined although its factors are not: {combination_text(c)} = "
            f"{c['value']:.4g} (base rig: {c['base']:.4g})"
        )
    fit = ident.fit
    con.print(f"fit: angle RMSE {fit['rmse_deg']:.4f} deg, fit {fit['fit_percent']:.2f} %")
    if ident.holdout:
        h = ident.holdout
        con.print(f"hold-out: angle RMSE {h['rmse_deg']:.4f} deg, fit {h['fit_percent']:.2f} %")
    if not ident.adequacy.adequate:
        con.print(f"warning: {ident.adequacy.message()}")
    con.print(f"wrote {out}/identified.toml, identification.json, report.md and figures")
    if ident.trustworthy:
        con.print(f"next: ehakit reproduce --rig {out}/identified.toml --out twin")
    elif not any(r.identifiable for r in ident.params):
        con.print("the logs determine none of the parameters: identified.toml is the base rig")


def excite_command(
    out: Annotated[Path, typer.Option("--out", "-o", help="Scenario TOML to write.")],
    kind: Annotated[str, typer.Option("--kind", help="multisine, chirp or prbs.")] = "multisine",
    duration: Annotated[
        float | None, typer.Option("--duration", help="Length [s] (default 60).")
    ] = None,
    amplitude: Annotated[
        float, typer.Option("--amplitude", help="Peak excursion about --center [deg].")
    ] = 15.0,
    center: Annotated[float, typer.Option("--center", help="Mid angle [deg].")] = 35.0,
    f_min: Annotated[float, typer.Option("--f-min", help="Lowest frequency [Hz].")] = 0.05,
    f_max: Annotated[
        float,
        typer.Option("--f-max", help="Highest frequency [Hz] (below the loop's bandwidth)."),
    ] = 1.5,
    tones: Annotated[int, typer.Option("--tones", help="Multisine: number of tones.")] = 12,
    seed: Annotated[int, typer.Option("--seed", help="prbs: seed of the random sequence.")] = 0,
    load_mass: Annotated[float, typer.Option("--load-mass", help="Hanging load [kg].")] = 1.0,
    rig: RigOption = None,
    for_params: Annotated[
        str | None,
        typer.Option(
            "--for",
            metavar="NAME,...",
            help="Propose the shortest experiment (at most --duration, which then defaults "
            "to 240 s) predicted to make these parameters identifiable on RIG (kind and "
            "duration chosen; band, centre, load as given).",
        ),
    ] = None,
    angle_only: Annotated[
        bool, typer.Option("--angle-only", help="With --for: the rig logs the angle only.")
    ] = False,
    controller: Annotated[
        str, typer.Option("--controller", "-c", help="With --for: the controller that runs it.")
    ] = "pid",
    force: Annotated[
        bool, typer.Option("--force", help="Overwrite OUT if excite wrote it.")
    ] = False,
) -> None:
    """Write an identification experiment as a scenario file (a reference for your controller).

    Run it with `ehakit simulate -c CONTROLLER -s OUT --csv log.csv` (or on the rig), then
    `ehakit identify log.csv --out DIR`. With --for, the experiment is chosen by the
    intervals it is predicted to give on --rig (your best guess of your rig).
    """
    with error_exit():
        _excite(
            out, kind, duration, amplitude, center, f_min, f_max, tones, seed, load_mass, rig,
            for_params, angle_only, controller, force,
        )  # fmt: skip


def _excite(out, kind, duration, amplitude, center, f_min, f_max, tones, seed, load_mass, rig,
            for_params, angle_only, controller, force) -> None:  # fmt: skip
    from ehakit.ident.excite import EXCITE_MARKER, Design, design, limits, scenario_toml
    from ehakit.outdir import check_output_file, write_text
    from ehakit.params.presets import load_rig

    check_output_file(out, "--out", force=force, first_line=EXCITE_MARKER,
                      what="a scenario written by ehakit excite")  # fmt: skip
    the_rig = load_rig(rig or DEFAULT_RIG)
    if duration is None:
        duration = 240.0 if for_params is not None else 60.0
    d = Design(kind, duration, amplitude, center, f_min, f_max, tones, seed, load_mass)
    scen = design(d, the_rig)
    if for_params is not None:
        d = _proposal(d, the_rig, for_params, angle_only, controller)
        kind, duration, amplitude = d.kind, d.duration, d.amplitude_deg
        scen = design(d, the_rig)
    write_text(out, scenario_toml(scen))
    lo, hi, speed = limits(the_rig)
    print(
        f"wrote {out}: {kind}, {duration:g} s, {center - amplitude:g}..{center + amplitude:g} "
        f"deg (rig travel {lo:.0f}..{hi:.0f} deg, speed limit {speed:.0f} deg/s)\n"
        f"next: ehakit simulate -c pid -s {out} --csv log.csv   (or record it on the rig)"
    )


def _proposal(d, rig, for_params: str, angle_only: bool, controller: str):
    """The design ``excite --for`` proposes, or a CliError saying what no design can do."""
    from ehakit.cli_common import CliError
    from ehakit.control import make_controller
    from ehakit.ident.excite import MARGIN, propose
    from ehakit.ident.space import parse_params

    params = parse_params(for_params)
    if any(p.where != "plant" for p in params):
        raise CliError("--for takes rig parameters (actuation_delay is a property of a log)")
    ctrl = make_controller(controller)
    sensors = "the angle only" if angle_only else "the angle and both chamber pressures"
    print(f"predicting intervals on {rig.name} under {controller}, logging {sensors}:")
    best, tried = propose(d, rig, params, ctrl, not angle_only, progress=print)
    if best is None:
        last = tried[-1] if tried else None
        missing = [n for n, ok in last.ok.items() if not ok] if last else []
        detail = (
            f"; with the longest ({last.design.kind}, {last.design.duration:g} s): "
            + ", ".join(f"{n} ×/÷{last.factors[n]:.3g}" for n in missing)
            if last else ""
        )  # fmt: skip
        raise CliError(
            f"no experiment tried makes {', '.join(missing) or for_params} identifiable "
            f"from {sensors} (needs ×/÷1.2 with a {MARGIN:g}x margin){detail}; fit fewer "
            "parameters" + (", or log the pressures" if angle_only else "")
        )
    print(
        f"proposed: {best.design.kind}, {best.design.duration:g} s, ±{best.design.amplitude_deg:g} "
        "deg: every parameter predicted within ×/÷1.2 with margin"
    )
    return best.design
