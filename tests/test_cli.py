"""The ``ehakit`` command line: outputs, refusals and error handling.

One full ``reproduce`` (about 8 s, plus a two-rig ensemble) is shared by the tests that read
its outputs; every other run is shortened with ``--set scenario.duration=...`` so the file
stays well under a minute.
"""

from __future__ import annotations

import hashlib
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

import ehakit as ek
from ehakit.cli import app
from ehakit.comparison import report
from ehakit.control import PAPER_CONTROLLERS
from ehakit.params.presets import DEFAULT_RIG
from ehakit.render import compact

runner = CliRunner()
SHORT = ["--set", "scenario.duration=1.0", "--set", "scenario.eval_window=0.5"]
INDEX_KEYS = ("Me_deg", "mu_deg", "sigma_deg", "rmse_deg", "u_max", "u_tv")
FIGURES = [f"{stem}.png" for stem in report.FIGURES]
ENSEMBLE_FIGURES = ["ensemble_bands.png"] + [
    f"ensemble_errors_{s}.png" for s in ek.scenario_names()
]
# A rig too coarse to integrate: RK4 with one 20 ms step per sample diverges at once.
# A short stroke (about +-29 deg): most references run into the end stop, so runs diverge
# physically. (A coarse RK4 step would diverge too, but is refused before running.)
COARSE_RIG = 'name = "coarse"\nbase = "air-friction-rig"\n[plant]\nV01 = 3e-6\nV02 = 3e-6\n'


def invoke(*args: str):
    """Run the CLI in-process; an exception that escaped the command is a test failure."""
    result = runner.invoke(app, list(args))
    if result.exception is not None and not isinstance(result.exception, SystemExit):
        raise AssertionError(f"uncaught {result.exception!r}") from result.exception
    return result


def strict_json(text: str):
    """Parse JSON, rejecting NaN and ±Infinity (which ``json.loads`` accepts by default)."""

    def reject(token: str):
        raise AssertionError(f"non-finite number {token} in JSON")

    return json.loads(text, parse_constant=reject)


def digest(folder: Path) -> dict[str, str]:
    return {
        str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def two_rigs(path: Path) -> Path:
    """A two-member ensemble: the default rig itself (its leakage and gain readings), and
    Table 1's leakage with PID's gains read another way (weights 3 and 1)."""
    from ehakit.evidence import Ensemble, Member, save_ensemble
    from ehakit.params.presets import load_readings

    own = {c: "rad-rad/s" for c in ("pid", "pidvff", "stw")} | load_readings(DEFAULT_RIG)
    other = {**own, "pid": "deg-rpm" if own["pid"] != "deg-rpm" else "rad-rad/s"}
    ct = ek.load_rig(DEFAULT_RIG).plant.Ct
    members = (
        Member("same", {"plant.Ct": ct}, own, 3.0),
        Member("leaky", {"plant.Ct": 4.267e-12}, other, 1.0),
    )
    summary = ["Two rigs made for the test: the default rig (weight 3) and Table 1's leakage (1)."]
    ens = Ensemble(members, base=DEFAULT_RIG, evidence="test",
                   provenance={"summary": summary, "diagnostics": {"sampler": "none"}})  # fmt: skip
    return save_ensemble(ens, path)


@pytest.fixture(scope="module")
def reproduced(tmp_path_factory):
    folder = tmp_path_factory.mktemp("reproduce")
    ensemble = two_rigs(folder / "two.parquet")
    out = folder / "results"
    result = invoke("reproduce", "--out", str(out), "--ensemble", str(ensemble))
    assert result.exit_code == 0, result.output
    return out, result


# ---------------------------------------------------------------------------------------
# reproduce
# ---------------------------------------------------------------------------------------


def test_reproduce_results_json_has_the_stated_form_with_finite_numbers(reproduced):
    out, _ = reproduced
    doc = strict_json((out / "results.json").read_text())
    assert doc["version"] == ek.__version__
    assert doc["plant"] == ek.load_rig(DEFAULT_RIG).to_dict()
    assert list(doc["scenarios"]) == ek.scenario_names()
    for scenario, runs in doc["scenarios"].items():
        assert list(runs) == list(PAPER_CONTROLLERS), scenario
        for controller, entry in runs.items():
            assert entry["diverged"] is False, (scenario, controller)
            for key in INDEX_KEYS:
                value = entry[key]
                assert isinstance(value, float) and math.isfinite(value), (scenario, key)
                assert value >= 0
            # Me is the largest |e1|, so it bounds the mean and the RMSE.
            assert entry["Me_deg"] >= entry["rmse_deg"] >= entry["mu_deg"] > 0
            # The paper's values sit beside, copied from the scenario file, never merged in.
            paper = ek.load_scenario(scenario).paper[controller]
            assert entry["paper"] == {
                "Me_deg": paper["Me"],
                "mu_deg": paper["mu"],
                "sigma_deg": paper["sigma"],
            }
            # ... and the ratio per cell is sim / paper of those two.
            for key, ref in entry["paper"].items():
                assert entry["ratio"][key] == pytest.approx(entry[key] / ref, rel=1e-12)
    # Provenance: the rig's departures from Table 1, who wins, the time taken.
    table1, default = ek.load_rig("table1").to_dict(), ek.load_rig(DEFAULT_RIG).to_dict()
    changed = {f"{s}.{k}" for s in ("plant", "sensor", "timing")
               for k, v in default[s].items() if table1[s][k] != v}  # fmt: skip
    assert {d["key"] for d in doc["departures"]} == changed
    assert set(doc["verdicts"]) == set(ek.scenario_names())
    assert doc["provenance"]["seconds"]["simulation"] > 0


def test_reproduce_over_an_ensemble_reports_bands_probabilities_and_every_member(reproduced):
    out, result = reproduced
    doc = strict_json((out / "results.json").read_text())
    section = doc["ensemble"]
    assert section["members"] == 2 and section["evidence"] == "test"
    assert section["summary"] == [
        "Two rigs made for the test: the default rig (weight 3) and Table 1's leakage (1)."
    ]
    assert section["diagnostics"] == {"sampler": "none"}
    rows = {m["member"]: m for m in section["member_runs"]}
    assert rows["leaky"]["readings"]["pid"] != rows["same"]["readings"]["pid"]
    assert rows["same"]["weight"] == 0.75
    for scenario, entries in doc["scenarios"].items():
        for controller, entry in entries.items():
            # the member "same" is the default rig with the default reading: equal runs
            mine = rows["same"]["scenarios"][scenario][controller]
            assert mine["Me_deg"] == entry["Me_deg"], (scenario, controller)
            cell = section["cells"][scenario][controller]
            assert cell["prediction"] == (controller == "esmobc")
            for key in ("Me_deg", "mu_deg", "sigma_deg"):
                c = cell[key]
                assert c["low"] <= c["median"] <= c["high"]
                assert c["low"] <= c["default_rig"] <= c["high"]
                assert c["paper"] == entry["paper"][key]
                assert c["paper_position"] in ("inside", "below", "above")
        for short in ("Me", "mu", "sigma"):
            probs = section["ranking"][scenario][short]["lowest"]
            assert sum(probs.values()) == pytest.approx(1.0)
    # the leaky rig's PID with its other reading is not the default rig's PID
    leaky = rows["leaky"]["scenarios"]["slow-light"]["pid"]["Me_deg"]
    assert leaky != doc["scenarios"]["slow-light"]["pid"]["Me_deg"]
    # terminal: the evidence first, then the ensemble's tables, the verdicts ensemble first
    text = " ".join(result.stdout.split())  # the terminal wraps at its width (80 here)
    assert text.index("What the evidence allows") < text.index("over the ensemble")
    assert section["summary"][0] in text
    assert text.index("slow-light, over 2 rigs") < text.index("default rig, slow-light")
    assert "over the ensemble, slow-light/esmobc" in result.stderr
    assert "Over the ensemble" in (out / "results.md").read_text()


def test_reproduce_indexes_agree_with_the_written_logs(reproduced):
    """The JSON numbers are recomputed from the Parquet log, so neither can be made up."""
    out, _ = reproduced
    doc = strict_json((out / "results.json").read_text())
    scen = ek.load_scenario("fast-light")
    log = pd.read_parquet(out / "logs" / "fast-light_esmobc.parquet")
    theta, ref = log["theta [rad]"].to_numpy(), log["ref [rad]"].to_numpy()
    window = slice(scen.eval_start(ek.load_rig(DEFAULT_RIG).timing.sample_time), None)
    e_deg = np.degrees(theta[window] - ref[window])
    entry = doc["scenarios"]["fast-light"]["esmobc"]
    # Parquet keeps float64: the same numbers up to the order of summation.
    assert np.abs(e_deg).max() == pytest.approx(entry["Me_deg"], rel=1e-12)
    assert np.abs(e_deg).mean() == pytest.approx(entry["mu_deg"], rel=1e-9)
    meta = pq.read_schema(out / "logs" / "fast-light_esmobc.parquet").metadata
    assert json.loads(meta[b"ehakit"])["rig"]["name"] == DEFAULT_RIG


def test_reproduce_writes_a_finite_parquet_log_per_run_and_the_figures(reproduced):
    out, _ = reproduced
    assert not list((out / "logs").glob("*.csv"))
    for scenario in ek.scenario_names():
        n_rows = ek.load_scenario(scenario).n_steps(1e-3)
        for controller in PAPER_CONTROLLERS:
            frame = pd.read_parquet(out / "logs" / f"{scenario}_{controller}.parquet")
            assert len(frame) == n_rows
            assert "theta [rad]" in frame.columns and "u [rad/s]" in frame.columns
            assert np.isfinite(frame.to_numpy()).all(), (scenario, controller)
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert figures == sorted(FIGURES + ENSEMBLE_FIGURES)
    for name in figures:
        data = (out / "figures" / name).read_bytes()
        assert data.startswith(b"\x89PNG\r\n\x1a\n") and len(data) > 10_000, name


def test_reproduce_prints_tables_2_to_4_with_the_paper_beside(reproduced):
    out, result = reproduced
    doc = strict_json((out / "results.json").read_text())
    for number in (2, 3, 4):
        assert f"Table {number}" in result.stdout
    for controller in PAPER_CONTROLLERS:
        assert controller in result.stdout
    assert "0.4426" in result.stdout  # the paper's ESMOBC Me, slow-light (Table 2)
    me = doc["scenarios"]["slow-light"]["esmobc"]["Me_deg"]
    assert compact(me, 3) in result.stdout  # the simulated value, beside it


def test_reproduce_refuses_a_non_empty_dir_without_force_and_leaves_it_untouched(reproduced):
    out, _ = reproduced
    before = digest(out)
    result = invoke("reproduce", "--out", str(out))
    assert result.exit_code == 2
    assert "--force" in result.stderr and str(out) in result.stderr
    assert "Traceback" not in result.output
    assert digest(out) == before


CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync"]  # fmt: skip


@pytest.mark.browser
def test_report_html_renders_every_table_and_figure_offline(reproduced, chromium_path):
    from playwright.sync_api import sync_playwright

    out, _ = reproduced
    html = (out / "report.html").read_text()
    assert "http://" not in html and "https://" not in html.replace("https://doi", "")
    doc = strict_json((out / "results.json").read_text())
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=chromium_path, headless=True,
                                    args=CHROMIUM_ARGS)  # fmt: skip
        page = browser.new_page()
        requests = []
        page.on("request", lambda r: requests.append(r.url))
        page.goto((out / "report.html").resolve().as_uri())
        # Tables 2-4: one per scenario, one row per controller, the paper's value beside.
        assert page.locator("table.results").count() == 3
        for scenario in ek.scenario_names():
            table = page.locator(f"#table-{scenario}")
            assert table.locator("tbody tr").count() == len(PAPER_CONTROLLERS)
            me = doc["scenarios"][scenario]["esmobc"]["Me_deg"]
            assert f"{me:.4g}" in table.inner_text()
        assert "0.4426" in page.locator("#table-slow-light").inner_text()
        # Every figure is there and decoded (an image that failed to load has width 0).
        images = page.locator("figure img")
        assert images.count() == len(report.FIGURES) + len(ENSEMBLE_FIGURES)
        widths = images.evaluate_all("els => els.map(e => e.complete ? e.naturalWidth : 0)")
        assert all(w > 0 for w in widths), widths
        for section in ("evidence", "verdict", "bands", "ranking", "tables", "warnings",
                        "figures", "provenance", "departures", "members"):  # fmt: skip
            assert page.locator(f"#{section}").count() == 1, section
        # The sections come in the order a reader needs them.
        tops = [page.locator(f"#{s}").evaluate("e => e.getBoundingClientRect().top")
                for s in ("evidence", "verdict", "bands", "ranking", "tables", "warnings",
                          "figures", "provenance")]  # fmt: skip
        assert tops == sorted(tops)
        assert doc["ensemble"]["summary"][0] in page.locator("#evidence + p + ul").inner_text()
        # The ensemble's tables: one per scenario, ESMOBC's row labelled a prediction.
        assert page.locator("table.bands").count() == 3
        assert "(prediction)" in page.locator("#bands-slow-light tbody tr").first.inner_text()
        assert page.locator("#ranking-table tbody tr").count() == 3 * len(PAPER_CONTROLLERS)
        # ESMOBC sits at the pump limit on the default rig: the warnings say so.
        warned = page.locator("#warnings + ul").inner_text()
        assert "pump limit" in warned and "xhe" in warned
        assert "plant.Ct" in page.locator("#departures").inner_text()
        caption = page.locator("#fig-fig10_disturbance_fast-light figcaption").inner_text()
        ratio = doc["scenarios"]["fast-light"]["esmobc"]["estimate_ratios"]["xhe"]
        assert f"{ratio:.2f}" in caption
        browser.close()
    # Nothing but the file itself and its data: URIs was requested.
    assert all(u.startswith(("file:", "data:")) for u in requests), requests


def test_reproduce_csv_keeps_csv_logs_and_runs_without_an_installed_ensemble(tmp_path, monkeypatch):
    # A 2-ms sample (20 RK4 steps each) halves the 12 runs; runs that diverge on it
    # write no log, the others a CSV with the units header.
    # The rig carries the gain readings that go with it; a --gains file wins over them.
    rig = tmp_path / "slow.toml"
    rig.write_text('name = "ts2"\n[timing]\nsample_time = 2e-3\nsubsteps = 20\n'
                   '[readings]\npid = "deg-rpm"\nstw = "deg-rad/s"\n')  # fmt: skip
    gains = tmp_path / "stw.toml"
    gains.write_text("[controllers.stw]\nl1 = 458.0\n")
    out = tmp_path / "out"
    from ehakit.evidence import ensemble as store

    monkeypatch.setattr(store, "shipped_ensembles", lambda: [])  # whatever the package ships
    result = invoke("reproduce", "--out", str(out), "--rig", str(rig), "--csv", "--gains",
                    str(gains))  # fmt: skip
    assert result.exit_code == 0, result.output
    assert "No ensemble: no ensemble is installed" in result.stdout
    doc = strict_json((out / "results.json").read_text())
    assert doc["ensemble"]["members"] == 0
    assert "no ensemble is installed" in doc["ensemble"]["reason"]
    assert doc["provenance"]["readings"] == {"pid": "deg-rpm", "stw": "deg-rad/s"}
    units = {c: doc["controllers"][c]["gain_units"] for c in ("pid", "pidvff", "stw")}
    assert units == {"pid": "deg-rpm", "pidvff": "rad-rad/s", "stw": "rad-rad/s"}
    finished = [(s, c) for s, runs in doc["scenarios"].items() for c, e in runs.items()
                if not e["diverged"]]  # fmt: skip
    assert finished
    assert sorted(p.name for p in (out / "logs").iterdir()) == sorted(
        f"{s}_{c}.csv" for s, c in finished
    )
    frame = pd.read_csv(out / "logs" / f"{finished[0][0]}_{finished[0][1]}.csv")
    assert "theta [rad]" in frame.columns
    assert (out / "report.html").is_file()


def test_reproduce_reports_diverged_runs_as_null_and_goes_on(tmp_path):
    rig = tmp_path / "coarse.toml"
    rig.write_text(COARSE_RIG)
    out = tmp_path / "out"
    result = invoke("reproduce", "--out", str(out), "--rig", str(rig), "--ensemble", "none")
    assert result.exit_code == 0, result.output
    assert "diverged" in result.stdout
    doc = strict_json((out / "results.json").read_text())
    assert doc["plant"]["name"] == "coarse"
    flags = []
    for runs in doc["scenarios"].values():
        assert len(runs) == len(PAPER_CONTROLLERS)
        for entry in runs.values():
            flags.append(entry["diverged"])
            if entry["diverged"]:
                assert entry["Me_deg"] is None and entry["u_tv"] is None
                assert entry["diverged_at_s"] > 0
            else:
                assert entry["Me_deg"] > 0
    assert any(flags) and not all(flags)  # diverged runs reported, the others went on
    # Figures are still written (with a note), so the output set does not depend on luck.
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(FIGURES)

    # --force writes into the non-empty directory; a user's own file there survives.
    mine = out / "notes.txt"
    mine.write_text("mine")
    again = invoke("reproduce", "--out", str(out), "--rig", str(rig), "--force", "--ensemble",
                   "none")  # fmt: skip
    assert again.exit_code == 0, again.output
    assert mine.read_text() == "mine"


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--rig", "no-such-preset"], "no-such-preset"),
        (["--rig", "/nonexistent/rig.toml"], "/nonexistent/rig.toml"),
        (["--bogus"], "--bogus"),
    ],
)
def test_reproduce_bad_input_exits_non_zero_with_a_message(tmp_path, args, needle):
    result = invoke("reproduce", "--out", str(tmp_path / "out"), *args)
    assert result.exit_code == 2
    assert needle in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "out" / "results.json").exists()


def test_reproduce_out_that_is_a_file_is_refused(tmp_path):
    target = tmp_path / "file.txt"
    target.write_text("keep")
    result = invoke("reproduce", "--out", str(target))
    assert result.exit_code == 2 and "not a folder" in result.stderr
    assert target.read_text() == "keep"


def test_rig_with_an_unknown_key_names_it(tmp_path):
    rig = tmp_path / "typo.toml"
    rig.write_text("[plant]\nAff = 12\n")
    result = invoke("reproduce", "--out", str(tmp_path / "out"), "--rig", str(rig))
    assert result.exit_code == 2 and "plant.Aff" in result.stderr


# ---------------------------------------------------------------------------------------
# simulate
# ---------------------------------------------------------------------------------------


def test_simulate_prints_the_indexes_beside_the_paper():
    result = invoke("simulate", "-c", "esmobc", "-s", "fast-light", *SHORT)
    assert result.exit_code == 0, result.output
    for key in ("Me_deg", "mu_deg", "sigma_deg", "rmse_deg", "u_max", "u_tv"):
        assert key in result.stdout
    assert "1.5766" in result.stdout  # Table 4, ESMOBC Me


def test_simulate_json_parses_and_applies_every_kind_of_override():
    sets = {
        "controller.Kp": "3000",
        "plant.Af": "11",
        "sensor.counts_per_rev": "40000",
        "scenario.reference.amplitude_deg": "15",
        "scenario.duration": "1.5",
        "scenario.eval_window": "0.5",
    }
    args = [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]
    result = invoke("simulate", "-c", "pid", "-s", "fast-light", "--json", *args)
    assert result.exit_code == 0, result.output
    doc = strict_json(result.stdout)
    assert doc["controller"] == "pid" and doc["diverged"] is False
    assert doc["paper"]["Me_deg"] == 3.4388
    assert doc["metadata"]["controller"]["Kp"] == 3000
    assert doc["metadata"]["rig"]["plant"]["Af"] == 11
    # The same run through the library gives the same numbers: the overrides reached it.
    scen = ek.load_scenario("fast-light").with_overrides(
        {"reference.amplitude_deg": 15, "duration": 1.5, "eval_window": 0.5}
    )
    rig = ek.load_rig().with_overrides({"plant.Af": 11, "sensor.counts_per_rev": 40000})
    from ehakit.params.presets import load_readings

    units = load_readings(DEFAULT_RIG).get("pid", "rad-rad/s")  # the rig's reading applies
    direct = ek.simulate(ek.make_controller("pid", Kp=3000, gain_units=units), scen, rig).metrics()
    for key in INDEX_KEYS:
        assert doc["metrics"][key] == pytest.approx(direct[key], rel=1e-12)
    default = strict_json(
        invoke("simulate", "-c", "pid", "-s", "fast-light", "--json", *SHORT).stdout
    )
    assert default["metrics"]["Me_deg"] != doc["metrics"]["Me_deg"]


def test_simulate_csv_refuses_to_overwrite_without_force(tmp_path):
    csv = tmp_path / "run.csv"
    first = invoke("simulate", "-c", "stw", "-s", "fast-light", *SHORT, "--csv", str(csv))
    assert first.exit_code == 0, first.output
    frame = pd.read_csv(csv)
    assert len(frame) == 1000 and np.isfinite(frame.to_numpy()).all()

    csv.write_text("my own data\n")
    refused = invoke("simulate", "-c", "stw", "-s", "fast-light", *SHORT, "--csv", str(csv))
    assert refused.exit_code == 2 and "--force" in refused.stderr
    assert csv.read_text() == "my own data\n"

    # --force replaces only what ehakit wrote: not the user's file, but an ehakit log.
    args = ("simulate", "-c", "stw", "-s", "fast-light", *SHORT, "--csv", str(csv), "--force")
    kept = invoke(*args)
    assert kept.exit_code == 2 and "not an ehakit log" in kept.stderr
    assert csv.read_text() == "my own data\n"
    csv.unlink()
    assert invoke(*args[:-1]).exit_code == 0
    forced = invoke(*args)
    assert forced.exit_code == 0
    assert csv.read_text().startswith("t [s],")


def test_simulate_divergence_exits_1_with_time_and_json(tmp_path):
    rig = tmp_path / "coarse.toml"
    rig.write_text(COARSE_RIG)
    result = invoke("simulate", "-c", "esmobc", "-s", "fast-light", "--plant", str(rig), "--json")
    assert result.exit_code == 1
    assert "diverged at t =" in result.stderr
    assert "Traceback" not in result.output
    doc = strict_json(result.stdout)
    assert doc["diverged"] is True and doc["diverged_at_s"] > 0


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["-c", "lqr", "-s", "fast-light"], "lqr"),
        (["-c", "pid", "-s", "medium-light"], "medium-light"),
        (["-c", "pid", "-s", "fast-light", "--set", "plant.Afx=1"], "plant.Afx"),
        (["-c", "pid", "-s", "fast-light", "--set", "controller.kp=1"], "controller.kp"),
        (["-c", "pid", "-s", "fast-light", "--set", "controller.observer.et=1"], "observer.et"),
        (["-c", "pid", "-s", "fast-light", "--set", "scenario.lenght=1"], "scenario.lenght"),
        (["-c", "pid", "-s", "fast-light", "--set", "motor.tau=1"], "motor.tau"),
        (["-c", "pid", "-s", "fast-light", "--set", "plant.V01=-1"], "plant.V01"),
        (["-c", "pid", "-s", "fast-light", "--set", "timing.sample_time=0"], "sample_time"),
        (["-c", "pid", "-s", "fast-light", "--set", "plant.Af=abc"], "plant.Af"),
        (["-c", "pid", "-s", "fast-light", "--set", "plant.Af=nan"], "plant.Af"),
        (["-c", "pid", "-s", "fast-light", "--set", "foo"], "foo"),
        (["-c", "pid", "-s", "fast-light", "--set", "plant.Af="], "plant.Af"),
        (["-c", "pid", "-s", "fast-light", "--set", "plant=1"], "plant"),
        (["-c", "pid", "-s", "fast-light", "--set", "plant.mass=3"], "scenario.load_mass"),
        (["-c", "pid", "-s", "fast-light", "--set", "controller.observer=3"], "group"),
        (["-c", "esmobc", "-s", "fast-light", "--set", "controller.printed_law=2"], "true or"),
        (["-c", "pid", "-s", "fast-light", "--set", "controller.gain_units=volts"], "volts"),
        (["-c", "pid", "-s", "fast-light", "--set", "scenario.eval_window=99"], "eval_window"),
        (["-c", "pid", "-s", "fast-light", "--plant", "/nonexistent/plant.toml"], "nonexistent"),
        (["-c", "pid", "-s", "fast-light", "--seed", "x"], "--seed"),
        (["-s", "fast-light"], "--controller"),
    ],
)
def test_simulate_bad_input_exits_2_naming_the_problem(args, needle):
    result = invoke("simulate", *args)
    assert result.exit_code == 2, result.output
    assert needle in result.output
    assert "Traceback" not in result.output


def test_simulate_errors_go_to_stderr_prefixed_error():
    result = invoke("simulate", "-c", "pid", "-s", "fast-light", "--set", "plant.V01=-1")
    assert result.stdout == ""
    assert result.stderr.startswith("error: plant.V01 = -1 is out of range")


# ---------------------------------------------------------------------------------------
# list, help, report helpers
# ---------------------------------------------------------------------------------------


def test_list_shows_controllers_with_gains_scenarios_and_presets():
    result = invoke("list")
    assert result.exit_code == 0, result.output
    for name in [*PAPER_CONTROLLERS, *ek.scenario_names(), *ek.params.presets.preset_names()]:
        assert name in result.stdout
    assert "k1=80" in result.stdout and "Kp=2250" in result.stdout
    assert f"{DEFAULT_RIG} (default)" in result.stdout


def test_list_params_prints_every_settable_group():
    result = invoke("list", "--params")
    assert result.exit_code == 0, result.output
    for title in ("plant.NAME", "sensor.NAME", "timing.NAME", "controller.observer.NAME"):
        assert title in result.stdout
    assert "pump_speed_max" in result.stdout and "(0, 1] m³" in result.stdout


def test_list_bad_option_exits_non_zero():
    result = invoke("list", "--nope")
    assert result.exit_code == 2 and "--nope" in result.output
    assert "Traceback" not in result.output


def test_help_does_not_import_numba():
    code = (
        "import sys\n"
        "sys.argv = ['ehakit', '--help']\n"
        "from ehakit.cli import main\n"
        "try:\n"
        "    main()\n"
        "except SystemExit as exc:\n"
        "    assert exc.code in (0, None), exc.code\n"
        "heavy = [m for m in ('numba', 'matplotlib', 'pandas') if m in sys.modules]\n"
        "assert not heavy, heavy\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    for command in ("reproduce", "simulate", "list"):
        assert command in done.stdout


@pytest.mark.parametrize("command", ["reproduce", "simulate", "list"])
def test_every_command_has_help(command):
    result = invoke(command, "--help")
    assert result.exit_code == 0
    assert "Usage" in result.stdout and "--" in result.stdout


def test_json_safe_writes_nan_as_null_and_infinity_as_text():
    # ehakit.jsonio's one convention: NaN (undefined) -> null, ±inf (a value) -> "inf"/"-inf"
    data = {"a": float("nan"), "b": [np.float64("inf"), 1.5, -math.inf], "c": np.int64(3)}
    expected = {"a": None, "b": ["inf", 1.5, "-inf"], "c": 3}
    assert report.json_safe(data) == expected
    assert strict_json(report.dump_json(data)) == expected


def test_a_finished_invocation_forgets_its_command_line(capsys):
    """The resume hint of a later command in the same process (a notebook, a test) must not
    name an earlier invocation's arguments: under xdist a calibrate's hint said
    'ehakit simulate -c esmobc ... --resume'."""
    from ehakit.cli import main
    from ehakit.cli_common import resume_command

    with pytest.raises(SystemExit) as done:
        main(["list"])
    assert done.value.code == 0
    fallback = "ehakit calibrate --out X --resume"
    assert resume_command(fallback) == fallback
