"""``ehakit analyze``: a thin command over :func:`ehakit.analysis.analyze`.

Register it in ``ehakit/cli.py`` with::

    from ehakit.analysis.cli import analyze_command

    app.command("analyze")(analyze_command)

It follows the conventions of every command: ``--set`` keys (:mod:`ehakit.overrides`),
``--rig``, errors and exit codes (:mod:`ehakit.cli_common`), the output-folder rule
(:mod:`ehakit.outdir`).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer

from ehakit.cli_common import CliError, RigOption, guarded

ANALYZE_OUTPUTS = ("report.md", "report.json", "statespace.npz")
MAX_POINTS = 100  # sliding points per scenario: ~1 s each on a shared 2-core machine


@guarded
def analyze_command(
    controller: Annotated[
        str, typer.Option("--controller", "-c", help="esmobc, pid, pidvff or stw.")
    ] = "esmobc",
    rig: RigOption = None,
    settings: Annotated[
        list[str] | None,
        typer.Option(
            "--set",
            metavar="KEY=VALUE",
            help="Override a parameter (repeatable), as for `ehakit simulate`: "
            "controller.k1=90, controller.observer.eta=3, plant.Af=12, "
            "timing.sample_time=2e-3; scenario.NAME applies to every scenario.",
        ),
    ] = None,
    scenario: Annotated[
        list[str] | None,
        typer.Option(
            "--scenario", "-s", help="Scenario name or TOML (repeatable). Default: all three."
        ),
    ] = None,
    points: Annotated[
        int,
        typer.Option(
            help=f"Sliding points per scenario reference (0: none; at most {MAX_POINTS})."
        ),
    ] = 8,
    sweep: Annotated[
        bool, typer.Option(help="Sweep the sampling time for the largest stable Ts.")
    ] = True,
    scan: Annotated[
        bool, typer.Option(help="Scan the stability of steady sliding against the speed.")
    ] = True,
    q_scale: Annotated[float, typer.Option(help="Theorem 1's weight Q = q_scale * I.")] = 1.0,
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Output directory for the report and figures.")
    ] = Path("analysis"),
    figures: Annotated[bool, typer.Option(help="Write the PNG figures.")] = True,
    force: Annotated[
        bool,
        typer.Option("--force", help="Replace the files ehakit wrote in OUT (others are kept)."),
    ] = False,
) -> None:
    """Stability analysis: Theorem 1, the boundary-layer ESMO, the linearised sampled loop.

    Writes OUT/report.md, OUT/report.json and the figures, and prints the report.

    OUT/statespace.npz holds the discrete closed loop (Phi, dt = Ts) and its parts at each point.

    docs/analysis.md explains every number.

    Example: ehakit analyze -c esmobc --rig table1 --set controller.observer.eta=3
    """
    _analyze(controller, rig, settings, scenario, points, sweep, scan, q_scale, out, figures,
             force)  # fmt: skip


def _analyze(
    controller: str,
    rig_name: str | None,
    items: list[str] | None,
    scenario_names_: list[str] | None,
    points: int,
    sweep: bool,
    scan: bool,
    q_scale: float,
    out: Path,
    figures: bool,
    force: bool,
) -> None:
    from ehakit.outdir import check_output, output_folder
    from ehakit.overrides import apply_settings, parse_settings

    parsed = parse_settings(items)
    check_output(out, "analyze", force=force, planned=_planned(figures))
    if not 0 <= points <= MAX_POINTS:
        raise CliError(
            f"--points {points}: allowed [0, {MAX_POINTS}] (each point costs about a second)"
        )
    if not 0 < q_scale < math.inf:
        raise CliError(f"--q-scale {q_scale}: must be positive and finite")

    import numpy as np

    from ehakit.analysis.report import analyze
    from ehakit.control import make_controller
    from ehakit.params.presets import DEFAULT_RIG, load_rig
    from ehakit.scenario import load_scenario, scenario_names

    base_rig = load_rig(rig_name or DEFAULT_RIG)
    ctrl = make_controller(controller)
    scens = []
    for name in scenario_names_ or scenario_names():
        the_rig, ctrl_set, scen = apply_settings(parsed, base_rig, ctrl, load_scenario(name))
        scens.append(scen)
    report = analyze(
        ctrl_set,
        the_rig,
        scens,
        n_points=points,
        sweep=sweep,
        scan=scan,
        Q=q_scale * np.eye(3),
    )
    with output_folder(out, "analyze", force=force, planned=_planned(figures)):
        _write(report, out, figures)


def _planned(figures: bool) -> tuple[str, ...]:
    """Top-level names analyze writes (the figures are PNG files in OUT)."""
    if not figures:
        return ANALYZE_OUTPUTS
    from ehakit.analysis.figures import FIGURES

    return ANALYZE_OUTPUTS + tuple(f"{name}.png" for name in FIGURES)


def _write(report, out: Path, figures: bool) -> None:
    import numpy as np

    from ehakit.outdir import atomic_path, write_text

    text = report.to_markdown()
    write_text(out / "report.md", text)
    report.write_json(out / "report.json")
    arrays: dict[str, np.ndarray] = {}
    for i, p in enumerate(report.points):
        lin = p.linearization
        for part in ("Phi", "Ap", "Bp", "Cp", "Ac", "Bc", "Cc", "Dc", "z"):
            arrays[f"p{i}_{part}"] = getattr(lin, part)
    written = ["report.md", "report.json"]
    if arrays:
        arrays["names"] = np.array(report.points[0].linearization.names)
        arrays["ts"] = np.array(report.sample_time)
        with atomic_path(out / "statespace.npz") as tmp:
            np.savez(tmp, **arrays)
        written.append("statespace.npz")
    if figures:
        from ehakit.analysis.figures import write_figures

        written += [p.name for p in write_figures(report, out)]
    typer.echo(text)
    typer.echo(f"wrote {', '.join(f'{out}/{w}' for w in written)}")
