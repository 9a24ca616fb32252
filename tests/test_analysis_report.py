"""`ehakit analyze` end to end: the report, its files and the command."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import ehakit as ek
from ehakit.analysis import analyze
from ehakit.params.presets import DEFAULT_RIG
from ehakit.scenario import load_scenario


@pytest.fixture(scope="module")
def report():
    scen = load_scenario("fast-light").with_overrides({"duration": 4.0, "eval_window": 2.0})
    rig = ek.load_rig("table1-low-leak")  # the key numbers were measured there
    return analyze(ek.make_controller("esmobc"), rig, [scen], n_points=2, sweep=False)


def test_report_carries_the_key_numbers(report):
    th = report.theorem1
    assert th.omega_positive and th.omega_positive[0][0] > 1e7  # Γ > 0 only far above 120
    assert report.boundary_layer.L_min_reduced == pytest.approx(135.0, rel=1e-6)
    # Forward Euler on the standstill friction slope -3840 1/s: Ts < 2 substeps / 3840, with
    # the default one ESMO step per sample 0.52 ms, below the 1 ms sample (observers/esmo.py).
    assert report.boundary_layer.ts_max_worst == pytest.approx(2 * 1 / 3840, rel=0.01)
    assert len(report.points) == 2
    for p in report.points:
        assert p.residual < 1e-5
        assert p.margins is not None
    assert report.speed_scans and report.speed_scans[0].unstable  # the Stribeck band
    text = report.to_markdown()
    for key in ("Γ_ESMO > 0", "9ω/8", "Closed loop linearised", "steady sliding", "Notes"):
        assert key in text


def test_report_json_is_plain_data(report, tmp_path):
    path = tmp_path / "r.json"
    report.write_json(path)
    data = json.loads(path.read_text())
    np.testing.assert_allclose(data["theorem1"]["P"], [[2, -1, -2], [-1, 2, -1], [-2, -1, 8]],
                               atol=1e-12)  # fmt: skip
    assert data["theorem1"]["omega_Gamma_positive"][0][1] == "inf"
    assert math.isclose(data["boundary_layer"]["L_per_s"], 250.0)


def test_analyze_command_writes_report_statespace_and_figures(tmp_path):
    typer = pytest.importorskip("typer")
    from typer.testing import CliRunner

    from ehakit.analysis.cli import analyze_command

    app = typer.Typer()
    app.command("analyze")(analyze_command)
    app.command("noop")(lambda: None)  # a second command keeps "analyze" a subcommand
    out = tmp_path / "an"
    result = CliRunner().invoke(
        app,
        ["analyze", "-c", "pid", "-s", "fast-light", "--points", "2", "--no-sweep",
         "--no-scan", "--set", "controller.Kp=2000", "--set", "timing.sample_time=1e-3",
         "--set", "scenario.duration=4", "--out", str(out)],
    )  # fmt: skip
    assert result.exit_code == 0, result.output
    assert f"pid on {DEFAULT_RIG}" in result.output
    for name in ("report.md", "report.json", "statespace.npz", "theorem1.png", "bode.png",
                 "nyquist.png", "boundary-layer.png", "eigenvalues.png"):  # fmt: skip
        assert (out / name).is_file(), name
    npz = np.load(out / "statespace.npz")
    assert npz["p0_Phi"].shape[0] == len(npz["names"])
    assert json.loads((out / "report.json").read_text())["controller"]["Kp"] == 2000
    # bad input: exit status 2 and an error line, as the other commands
    for args in (
        ["--set", "k1"],
        ["--out", str(out)],
        ["-c", "nope", "--out", str(tmp_path / "x")],
    ):
        bad = CliRunner().invoke(app, ["analyze", *args])
        assert bad.exit_code == 2, (args, bad.output)


def test_report_renders_through_the_render_layer(report):
    """Markdown and HTML come from one Document: the same sections and table rows."""
    doc = report.document()
    md, html = report.to_markdown(), report.to_html()
    assert md == doc.to_markdown()
    for key in ("Theorem 1 (ESMO in sliding mode)", "Closed loop linearised", "Notes"):
        assert key in md and key in html
    rules = [line for line in md.splitlines() if line.startswith("|---")]
    assert html.count("<table>") == len(rules) == 2
    assert md.count("\n| fast-light |") == len(report.points)
