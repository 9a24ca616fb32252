"""Reliability: bad input on every command, the output-folder rule, pre-run checks.

The battery runs the real entry point (:func:`ehakit.cli.main`) in-process: for every case
the exit code, exactly one ``error:`` line, no traceback, and a hash of the whole working
folder (the user's notes, subfolders, files) before and after: nothing lost or changed.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import shlex
import tracemalloc
import warnings
from pathlib import Path

import numpy as np
import pytest

import ehakit as ek
from ehakit.cli import main
from ehakit.outdir import MANIFEST, OutputFolderError, check_output, output_folder
from ehakit.params.presets import load_rig
from ehakit.scenario import load_scenario
from ehakit.sim.preflight import (
    MEMORY_LIMIT,
    PreflightError,
    check_observer,
    check_run,
    rk4_bound,
    run_bytes,
)

SPEC = """\
[montecarlo]
name = "tiny"
controllers = ["pid"]
scenarios = ["fast-light"]
runs = 4
seed = 1
chunk_size = 2
keep_worst = 1

[parameters]
"plant.beta" = { dist = "uniform", percent = 20 }
"scenario.duration" = 0.5
"scenario.eval_window" = 0.25
"""
SIM = ["simulate", "-c", "pid", "-s", "fast-light"]
RUN = ["run", "-c", "pid", "-s", "fast-light", "--hardware", "udp://127.0.0.1:9"]


def tree_hash(root: Path) -> dict[str, str]:
    """Relative path -> sha256 of every file (and "dir" for every folder) under ``root``."""
    out = {}
    for dirpath, dirs, files in os.walk(root):
        for d in dirs:
            out[str(Path(dirpath, d).relative_to(root))] = "dir"
        for f in files:
            p = Path(dirpath, f)
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def run_cli(capsys, *args: str) -> tuple[int, str, str]:
    """Exit code, stdout, stderr of ``ehakit ARGS`` through the console-script entry point."""
    with pytest.raises(SystemExit) as info:
        main(list(args))
    captured = capsys.readouterr()
    code = info.value.code
    return (0 if code is None else int(code)), captured.out, captured.err


@pytest.fixture
def workspace(tmp_path, monkeypatch):
    """A working folder with a user's results folder, a plain file and hostile inputs."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("DASK_SCHEDULER_ADDRESS", raising=False)
    user = tmp_path / "user"
    (user / "sub").mkdir(parents=True)
    (user / "notes.txt").write_text("my notes\n")
    (user / "sub" / "data.csv").write_text("1,2\n")
    (tmp_path / "file.txt").write_text("a file\n")
    (tmp_path / "junk.toml").write_bytes(bytes(range(256)) * 3)
    (tmp_path / "empty.toml").write_text("# nothing\n")
    (tmp_path / "dir.toml").mkdir()
    (tmp_path / "spec.toml").write_text(SPEC)
    (tmp_path / "huge.toml").write_text(SPEC.replace("runs = 4", "runs = 1000000000"))
    (tmp_path / "bad.toml").write_text("[plant\nAf = \n")
    (tmp_path / "exits.py").write_text("import sys\nsys.exit(0)\n")  # a plug-in that exits
    _hostile_ensembles(tmp_path)
    return tmp_path


def _hostile_ensembles(folder: Path) -> None:
    """Parquet files that are not usable ensembles: no ehakit metadata; a member with an
    unknown rig key; one with a leakage outside its range; a base that is no preset."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ehakit.evidence import Ensemble, Member, save_ensemble

    pq.write_table(pa.table({"member": ["a"], "weight": [1.0]}), folder / "plain.parquet")
    for name, overrides, base in (
        ("unknown-key", {"plant.nosuch": 1.0}, "table1"),
        ("out-of-range", {"plant.Ct": -1.0}, "table1"),
        ("bad-base", {"plant.Ct": 1e-13}, "nosuch-preset"),
    ):
        ens = Ensemble(members=(Member("m0", overrides),), base=base)
        save_ensemble(ens, folder / f"{name}.parquet")


BATTERY = {
    # reproduce
    "reproduce-out-is-a-file": ["reproduce", "--out", "file.txt"],
    "reproduce-out-under-a-file": ["reproduce", "--out", "file.txt/sub"],
    "reproduce-out-not-empty": ["reproduce", "--out", "user"],
    "reproduce-rig-empty": ["reproduce", "--out", "new", "--rig", "empty.toml"],
    "reproduce-rig-binary": ["reproduce", "--out", "new", "--rig", "junk.toml"],
    "reproduce-rig-folder": ["reproduce", "--out", "new", "--rig", "dir.toml"],
    "reproduce-rig-missing": ["reproduce", "--out", "new", "--rig", "nosuch.toml"],
    "reproduce-rig-bad-toml": ["reproduce", "--out", "new", "--rig", "bad.toml"],
    "reproduce-gains-binary": ["reproduce", "--out", "new", "--gains", "junk.toml"],
    "reproduce-bad-option": ["reproduce", "--out", "new", "--seed", "x"],
    "reproduce-ensemble-missing": ["reproduce", "--out", "new", "--ensemble", "nosuch.parquet"],
    "reproduce-ensemble-unknown-name": ["reproduce", "--out", "new", "--ensemble", "nosuch"],
    "reproduce-ensemble-binary": ["reproduce", "--out", "new", "--ensemble", "junk.toml"],
    "reproduce-ensemble-folder": ["reproduce", "--out", "new", "--ensemble", "dir.toml"],
    "reproduce-ensemble-empty": ["reproduce", "--out", "new", "--ensemble", ""],
    "reproduce-ensemble-no-metadata": ["reproduce", "--out", "new", "--ensemble", "plain.parquet"],
    "reproduce-ensemble-unknown-key": [
        "reproduce",
        "--out",
        "new",
        "--ensemble",
        "unknown-key.parquet",
    ],
    "reproduce-ensemble-out-of-range": [
        "reproduce",
        "--out",
        "new",
        "--ensemble",
        "out-of-range.parquet",
    ],
    "reproduce-ensemble-bad-base": ["reproduce", "--out", "new", "--ensemble", "bad-base.parquet"],
    # simulate
    "simulate-memory": [*SIM, "--set", "scenario.duration=100000"],
    "simulate-rk4": [
        "simulate",
        "-c",
        "esmobc",
        "-s",
        "fast-light",
        "--set",
        "plant.beta=1e10",
        "--set",
        "timing.substeps=1",
    ],
    "simulate-nyquist": [*SIM, "--set", "scenario.reference.frequency_hz=600"],
    # starts at 25 - 200 = -175 deg, outside the stroke (the RK4 check took a sqrt of it)
    "simulate-seed-beyond-int64": [*SIM, "--seed", str(2**63)],
    "simulate-start-outside-stroke": [*SIM, "--set", "scenario.reference.amplitude_deg=200"],
    "simulate-set-no-value": [*SIM, "--set", "plant.Af"],
    "simulate-set-text": [*SIM, "--set", "plant.Af=abc"],
    "simulate-set-nan": [*SIM, "--set", "plant.Af=nan"],
    "simulate-set-unknown": [*SIM, "--set", "nosuch.x=1"],
    "simulate-set-group": [*SIM, "--set", "controller.observer=3"],
    "simulate-set-range": [*SIM, "--set", "timing.sample_time=-1"],
    "simulate-controller": ["simulate", "-c", "lqr", "-s", "fast-light"],
    "simulate-plugin-exits-at-import": ["simulate", "-c", "exits.py:X", "-s", "fast-light"],
    "simulate-scenario-binary": ["simulate", "-c", "pid", "-s", "junk.toml"],
    "simulate-scenario-folder": ["simulate", "-c", "pid", "-s", "dir.toml"],
    "simulate-csv-users-file": [*SIM, "--csv", "user/notes.txt", "--force"],
    "simulate-csv-folder": [*SIM, "--csv", "user"],
    "simulate-csv-no-folder": [*SIM, "--csv", "nowhere/x.csv"],
    "simulate-rig-empty": [*SIM, "--rig", "empty.toml"],
    "simulate-missing-option": ["simulate", "-c", "pid"],
    "empty-rig": [*SIM, "--rig", ""],  # was the default rig, silently
    "empty-out": ["reproduce", "--out", "", "--force"],  # was the current folder
    "empty-out-equals": ["analyze", "--out=", "--force"],
    # list
    "list-bad-option": ["list", "--bogus"],
    "unknown-command": ["nosuch"],
    # analyze
    "analyze-out-is-a-file": ["analyze", "--out", "file.txt"],
    "analyze-out-not-empty": ["analyze", "--out", "user"],
    "analyze-points": ["analyze", "--out", "new", "--points", "-1"],
    "analyze-points-huge": ["analyze", "--out", "new", "--points", "100000000"],
    "analyze-no-esmo": ["analyze", "--out", "new", "-c", "adrc"],  # was exit 3
    "analyze-q-scale-inf": ["analyze", "--out", "new", "--q-scale", "inf"],
    "analyze-rig-binary": ["analyze", "--out", "new", "--rig", "junk.toml"],
    "analyze-set": ["analyze", "--out", "new", "--set", "controller.k1=-5"],
    # studies
    "montecarlo-spec-binary": ["montecarlo", "junk.toml", "--out", "new"],
    "montecarlo-spec-folder": ["montecarlo", "dir.toml", "--out", "new"],
    "montecarlo-spec-missing": ["montecarlo", "nosuch.toml", "--out", "new"],
    "montecarlo-spec-empty": ["montecarlo", "empty.toml", "--out", "new"],
    "montecarlo-out-is-a-file": ["montecarlo", "spec.toml", "--out", "file.txt"],
    "montecarlo-out-under-a-file": ["montecarlo", "spec.toml", "--out", "file.txt/x"],
    "montecarlo-out-not-empty": ["montecarlo", "spec.toml", "--out", "user"],
    "montecarlo-scheduler": ["montecarlo", "spec.toml", "--out", "new", "--scheduler", "not a url"],
    "montecarlo-resume-nothing": ["montecarlo", "spec.toml", "--out", "new", "--resume"],
    "montecarlo-resume-force": ["montecarlo", "spec.toml", "--out", "new", "--resume", "--force"],
    "sweep-wrong-kind": ["sweep", "spec.toml", "--out", "new"],
    "montecarlo-memory": ["montecarlo", "huge.toml", "--out", "new"],
    # tune
    "tune-budget-below-population": ["tune", "-c", "pid", "--budget", "4", "--out", "new"],
    "tune-controller": ["tune", "-c", "lqr", "--out", "new"],
    "tune-out-is-a-file": ["tune", "-c", "pid", "--out", "file.txt"],
    "tune-out-not-empty": ["tune", "-c", "pid", "--out", "user"],
    "tune-resume-nothing": ["tune", "-c", "pid", "--out", "new", "--resume"],
    "tune-spread": ["tune", "-c", "pid", "--out", "new", "--spread", "5"],
    "tune-popsize": ["tune", "-c", "pid", "--out", "new", "--popsize", "-3"],
    "tune-duration": ["tune", "-c", "pid", "--out", "new", "--tune-duration", "1"],
    "tune-workers": ["tune", "-c", "pid", "--out", "new", "--workers", "0"],
    "calibrate-workers": ["calibrate", "--out", "new", "--workers", "0"],
    "tune-rig-binary": ["tune", "-c", "pid", "--out", "new", "--rig", "junk.toml"],
    # excite (issue 14)
    "excite-tones-zero": ["excite", "--out", "e.toml", "--tones", "0"],  # was 1 tone, exit 0
    "excite-tones-huge": ["excite", "--out", "e.toml", "--tones", "100000000"],  # 800 MB
    "excite-duration-inf": ["excite", "--out", "e.toml", "--duration", "inf"],
    "excite-onto-users-file": ["excite", "--out", "user/notes.txt", "--force"],
    # run (issue 13): checked before OUT is created, nothing listens on the port
    "run-rt-priority": [*RUN, "--out", "r", "--rt-priority", "1000"],  # created OUT first
    "run-pressure-limit-nan": [*RUN, "--out", "r", "--pressure-limit", "nan"],  # trip off
    "run-link-timeout-inf": [*RUN, "--out", "r", "--link-timeout-ms", "inf"],
    # calibrate
    "calibrate-out-is-a-file": ["calibrate", "--out", "file.txt"],
    "calibrate-out-not-empty": ["calibrate", "--out", "user"],
    "calibrate-budget": ["calibrate", "--out", "new", "--budget", "huge"],
    "calibrate-readings": ["calibrate", "--out", "new", "--readings", "furlongs"],
    "calibrate-params": [
        "calibrate",
        "--out",
        "new",
        "--budget",
        "smoke",
        "--params",
        "plant.nosuch",
    ],
}


@pytest.mark.parametrize("case", sorted(BATTERY))
def test_bad_input_gives_one_error_line_exit_2_and_changes_nothing(case, workspace, capsys):
    before = tree_hash(workspace)
    code, out, err = run_cli(capsys, *BATTERY[case])
    assert code == 2, (case, out, err)
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, err
    assert "Traceback" not in out + err
    assert tree_hash(workspace) == before  # nothing created, lost or changed


def test_dask_address_from_the_environment_is_checked(workspace, capsys, monkeypatch):
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", "junk")
    before = tree_hash(workspace)
    code, _, err = run_cli(capsys, "montecarlo", "spec.toml", "--out", "new")
    assert code == 2 and "$DASK_SCHEDULER_ADDRESS" in err and "Traceback" not in err
    assert tree_hash(workspace) == before


def test_version_and_exit_codes_in_help(capsys):
    code, out, _ = run_cli(capsys, "--version")
    assert code == 0 and out.strip() == f"ehakit {ek.__version__}"
    code, out, _ = run_cli(capsys, "--help")
    assert code == 0 and "130" in out and "interrupted" in out


def test_file_errors_name_the_file(workspace, capsys):
    for name, needle in [
        ("junk.toml", "not UTF-8"),
        ("dir.toml", "is a directory"),
        ("nosuch.toml", "no such file"),
        ("empty.toml", "is empty"),
    ]:
        _, _, err = run_cli(capsys, *SIM, "--rig", name)
        assert name in err and needle in err, err


# --- the output-folder rule -----------------------------------------------------------------


def test_force_replaces_only_what_ehakit_wrote(tmp_path):
    out = tmp_path / "o"
    with output_folder(out, "demo", planned=("a.txt", "figs")) as f:
        (out / "a.txt").write_text("1")
        f.path("figs/x.png").write_bytes(b"png")
    (out / "notes.txt").write_text("mine")
    (out / "mine").mkdir()
    (out / "mine" / "k.txt").write_text("k")
    with pytest.raises(OutputFolderError, match="not empty"):
        check_output(out, "demo", planned=("a.txt", "figs"))
    with output_folder(out, "demo", force=True, planned=("a.txt", "figs")):
        (out / "a.txt").write_text("2")
    assert (out / "a.txt").read_text() == "2" and not (out / "figs" / "x.png").exists()
    assert (out / "notes.txt").read_text() == "mine" and (out / "mine" / "k.txt").exists()
    # A user's file inside a folder ehakit writes is named and kept, even with --force.
    (out / "figs").mkdir()
    (out / "figs" / "my-sketch.png").write_bytes(b"sketch")
    with pytest.raises(OutputFolderError, match=r"my-sketch\.png was not written by ehakit"):
        check_output(out, "demo", force=True, planned=("a.txt", "figs"))
    assert (out / "figs" / "my-sketch.png").read_bytes() == b"sketch"
    manifest = json.loads((out / MANIFEST).read_text())
    assert manifest["files"] == ["a.txt"] and manifest["complete"] is True


def test_a_file_ehakit_did_not_write_is_never_replaced(tmp_path):
    out = tmp_path / "o"
    out.mkdir()
    (out / "report.md").write_text("the user's report")
    with pytest.raises(OutputFolderError, match="was not written by ehakit"):
        check_output(out, "demo", force=True, planned=("report.md",))
    assert (out / "report.md").read_text() == "the user's report"


def test_an_interrupted_run_is_replaced_without_force(tmp_path):
    out = tmp_path / "o"
    with pytest.raises(KeyboardInterrupt), output_folder(out, "demo", planned=("r.json",)):
        (out / "r.json").write_text("half")
        raise KeyboardInterrupt
    assert json.loads((out / MANIFEST).read_text())["complete"] is False
    with output_folder(out, "demo", planned=("r.json",)):  # no --force needed
        (out / "r.json").write_text("whole")
    assert (out / "r.json").read_text() == "whole"
    with pytest.raises(OutputFolderError, match="not empty"):  # a finished run needs --force
        check_output(out, "demo", planned=("r.json",))


def test_out_that_cannot_be_created(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputFolderError, match="is a file"):
        check_output(tmp_path / "f" / "deeper" / "out", "demo")
    with pytest.raises(OutputFolderError, match="not a folder"):
        check_output(tmp_path / "f", "demo")


def test_montecarlo_force_keeps_the_users_notes_and_subfolder(workspace, capsys):
    code, _, err = run_cli(capsys, "montecarlo", "spec.toml", "--out", "mc", "--no-figures")
    assert code == 0, err
    mc = workspace / "mc"
    (mc / "notes.txt").write_text("keep me")
    (mc / "mine").mkdir()
    (mc / "mine" / "plot.py").write_text("print(1)")
    code, _, err = run_cli(capsys, "montecarlo", "spec.toml", "--out", "mc", "--no-figures")
    assert code == 2 and "--force" in err
    code, _, err = run_cli(
        capsys, "montecarlo", "spec.toml", "--out", "mc", "--force", "--no-figures"
    )
    assert code == 0, err
    assert (mc / "notes.txt").read_text() == "keep me"
    assert (mc / "mine" / "plot.py").read_text() == "print(1)"
    assert (mc / "summary.json").is_file()


def test_ctrl_c_during_montecarlo_says_how_to_resume(workspace, capsys, monkeypatch):
    from ehakit.study import store

    real = store.StudyFolder.write_chunk
    calls = {"n": 0}

    def interrupted(self, chunk, table):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(self, chunk, table)

    monkeypatch.setattr(store.StudyFolder, "write_chunk", interrupted)
    code, _, err = run_cli(
        capsys, "montecarlo", "spec.toml", "--out", "my mc", "--no-figures", "--force"
    )
    assert code == 130 and "Traceback" not in err
    # The printed command is the user's own (options kept, --force dropped, a path with a
    # space quoted) and it works as printed.
    hint = err.strip().splitlines()[-1].split("continue with: ")[1]
    assert hint == "ehakit montecarlo spec.toml --out 'my mc' --no-figures --resume"
    monkeypatch.setattr(store.StudyFolder, "write_chunk", real)
    code, out, err = run_cli(capsys, *shlex.split(hint)[1:])
    assert code == 0, err
    assert "already done 1" in out


def test_the_resume_command_keeps_the_users_options():
    from ehakit import cli_common

    cli_common.record_command_line(
        ["tune", "-c", "all", "--variations", "1", "--out", "a b", "--force"]
    )
    try:
        assert cli_common.resume_command("x", replace={"-c": "pid"}) == (
            "ehakit tune -c pid --variations 1 --out 'a b' --resume"
        )
        cli_common.record_command_line(["calibrate", "--resume", "--controller=all"])
        assert cli_common.resume_command("x", replace={"--controller": "stw"}) == (
            "ehakit calibrate --resume --controller=stw"
        )
    finally:
        cli_common._ARGV = None
    assert cli_common.resume_command("fallback") == "fallback"


# --- pre-run checks ---------------------------------------------------------------------------


def test_memory_guard_refuses_before_allocating():
    rig = load_rig("default-rig")
    scen = load_scenario("slow-light").with_overrides({"duration": 100000.0})
    tracemalloc.start()
    with pytest.raises(PreflightError, match=r"19\.\d GiB"):
        ek.simulate(ek.make_controller("pid"), scen, rig)
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 50 * 2**20  # refused with the number, nothing of the 19 GiB allocated
    assert run_bytes(10_000, 23, True) < MEMORY_LIMIT < run_bytes(10**8, 23, False)


def test_rk4_bound_refuses_a_stiff_plant_and_the_refused_answer_is_wrong():
    from ehakit.result import RunResult
    from ehakit.sim.run import execute, prepare

    stiff = load_rig("air-friction-rig").with_overrides({"plant.beta": 1e10})
    scen = load_scenario("fast-light")
    with pytest.raises(PreflightError, match=r"timing\.substeps >= 2"):
        ek.simulate(
            ek.make_controller("esmobc"), scen, stiff.with_overrides({"timing.substeps": 1})
        )
    assert rk4_bound(stiff, scen).min_substeps == 2
    # A run that opens a relief valve is checked there, on its log: a valve part-way open
    # is the plant's stiffest mode. At beta = 1e10 ESMOBC's saturated command reaches it
    # and 10 substeps are unstable there (Me was 0.51 deg against 0.19-0.25 at 20-80).
    stiff_default = load_rig("default-rig").with_overrides({"plant.beta": 1e10})
    with pytest.raises(PreflightError, match=r"relief valve.*timing\.substeps >= (\d+)") as info:
        ek.simulate(ek.make_controller("esmobc"), "slow-light", stiff_default)
    need = int(re.search(r"substeps >= (\d+)", str(info.value)).group(1))
    assert 10 < need <= 100
    ek.simulate(  # enough substeps: runs
        ek.make_controller("esmobc"),
        load_scenario("slow-light").with_overrides({"duration": 2.0, "eval_window": 1.0}),
        stiff_default.with_overrides({"timing.substeps": need}),
    )
    assert rk4_bound(load_rig("default-rig"), scen).min_substeps <= 10  # the presets pass

    # What the refusal prevents: the unchecked engine at 1 substep gives an answer 25x off
    # (ESMOBC, default rig); at the bound it is within 10 % of the fine step (measured:
    # the bound is necessary, not sufficient, docs/reliability.md).
    rig = load_rig("default-rig")
    short = scen.with_overrides({"duration": 12.0, "eval_window": 5.0})
    ctrl = ek.make_controller("esmobc")
    with pytest.raises(PreflightError):
        check_run(ctrl, short, rig.with_overrides({"timing.substeps": 1}))

    def me(sub):
        r = rig.with_overrides({"timing.substeps": sub})
        inp = prepare(ctrl, short, r)
        res = RunResult(
            log=execute(inp),
            controller=ctrl,
            scenario=short,
            rig=r,
            seed=0,
            eval_start=inp.eval_start,
            u_limit=inp.u_limit,
        )
        return res.metrics()["Me_deg"]

    fine = me(10)
    assert me(1) > 10 * fine
    assert me(rk4_bound(rig, short).min_substeps) == pytest.approx(fine, rel=0.15)


def test_nyquist_refused_and_observer_warned(capsys):
    rig = load_rig("default-rig")
    scen = load_scenario("fast-light")
    with pytest.raises(PreflightError, match="Nyquist"):
        check_run(
            ek.make_controller("pid"), scen.with_overrides({"reference.frequency_hz": 500}), rig
        )
    assert check_run(ek.make_controller("esmobc"), scen, rig) == []  # the defaults are fine
    slow = ek.make_controller("esmobc").with_overrides({"observer.eta": 0.5})  # L = 62.5 < 135
    assert any("Hurwitz" in w for w in check_observer(slow, rig))
    euler = ek.make_controller("esmobc").with_overrides(
        {"observer.substeps": 1, "observer.eta": 40.0}
    )
    assert any("forward-Euler" in w for w in check_observer(euler, rig))
    code, out, err = run_cli(
        capsys,
        "simulate",
        "-c",
        "esmobc",
        "-s",
        "fast-light",
        "--json",
        "--set",
        "controller.observer.eta=0.5",
        "--set",
        "scenario.duration=6",
        "--set",
        "scenario.eval_window=2",
    )
    assert code == 0, err
    assert "warning: observer eta/eps" in err
    assert any("Hurwitz" in w for w in json.loads(out)["warnings"])


def test_a_command_pinned_at_the_pump_limit_is_warned(capsys):
    code, out, err = run_cli(
        capsys,
        *SIM,
        "--json",
        "--set",
        "plant.pump_speed_max=5",
        "--set",
        "scenario.duration=6",
        "--set",
        "scenario.eval_window=2",
    )
    assert code == 0, err
    doc = json.loads(out)
    assert doc["metrics"]["sat_frac"] >= 0.95
    assert any("pump limit" in w for w in doc["warnings"]) and "warning:" in err


def test_a_command_at_the_limit_and_estimates_that_explain_nothing_are_warned(capsys):
    """ESMOBC on the default rig: at the pump limit ~37 % of the window (more than 5 %),
    and its x3 and disturbance estimates miss their targets by more than half their rms.
    simulate --json shows the same warnings check_result gives reproduce."""
    from ehakit.sim.preflight import check_result, run_estimate_ratios

    short = ["--set", "scenario.duration=4", "--set", "scenario.eval_window=2"]
    code, out, err = run_cli(capsys, "simulate", "-c", "esmobc", "-s", "fast-light", "--json",
                             *short)  # fmt: skip
    assert code == 0, err
    doc = json.loads(out)
    assert 0.05 < doc["metrics"]["sat_frac"] < 0.95
    limit = [w for w in doc["warnings"] if "pump limit" in w]
    assert len(limit) == 1 and f"{100 * doc['metrics']['sat_frac']:.0f} %" in limit[0]
    missed = [w for w in doc["warnings"] if "estimate" in w]
    assert any("xhe" in w for w in missed) and not any("xh2" in w for w in missed)
    assert err.count("warning:") == len(doc["warnings"])
    scen = load_scenario("fast-light").with_overrides({"duration": 4.0, "eval_window": 2.0})
    result = ek.simulate(ek.make_controller("esmobc"), scen)
    assert check_result(result) == doc["warnings"]
    ratios = run_estimate_ratios(result)
    assert ratios["xhe"] > 0.5 > ratios["xh2"]
    # The matched rig (truth = ESMOBC's model): never at the limit, estimates follow: quiet.
    matched = ek.simulate(ek.make_controller("esmobc"), scen, "table1")
    assert matched.metrics()["sat_frac"] == 0
    assert max(run_estimate_ratios(matched).values()) < 0.5
    assert check_result(matched) == []
    # A baseline has no ESMO to judge.
    assert run_estimate_ratios(ek.simulate(ek.make_controller("pid"), scen)) == {}


def test_the_limit_warning_starts_above_five_percent():
    from ehakit.sim.preflight import estimate_warnings, limit_warning

    assert limit_warning(0.05, 2000.0) == [] and limit_warning(None, 2000.0) == []
    assert "6 %" in limit_warning(0.06, 2000.0)[0]
    assert "not the controller" in limit_warning(0.97, 2000.0)[0]
    assert estimate_warnings({"xh2": 0.5, "xh3": 0.2}) == []
    (only,) = estimate_warnings({"xh2": 0.1, "xhe": 1.0})
    assert "xhe" in only and "1.00 x" in only


# --- margins: ehakit's against python-control's, decided by closed-loop eigenvalues ----------


def test_margins_agree_with_python_control_and_the_perturbed_closed_loop():
    control = pytest.importorskip("control")
    from ehakit.analysis.linearize import (
        default_frequencies,
        loop_frequency_response,
        margins,
        perturbed_radius,
    )
    from ehakit.analysis.operating import sliding_point

    point = sliding_point(ek.make_controller("pid"), load_rig("default-rig"), 0.6, 1.0, 1.0)
    lin = point.linearize()
    m = margins(lin)
    w = default_frequencies(lin.ts)
    # The frequency response equals the exported state space's...
    L = lin.loop_ss()
    zs = np.exp(1j * w[::400] * lin.ts)
    direct = np.array([complex(np.squeeze(L(z))) for z in zs])
    assert np.allclose(loop_frequency_response(lin, w[::400]), direct, rtol=1e-9)
    # ... and python-control on it gives ehakit's margins.
    gm, pm, sm, *_ = control.stability_margins(
        control.frd(loop_frequency_response(lin, w), w, dt=lin.ts)
    )
    assert (gm, pm, sm) == pytest.approx((m.gain_margin, m.phase_margin, m.stability_margin))
    assert len(m.phase_crossings) >= 1 and len(m.gain_crossings) >= 1
    # The closed-loop eigenvalues decide: stable just inside both margins, unstable outside.
    gm = m.gain_margin
    assert perturbed_radius(lin, 0.99 * gm) < 1 < perturbed_radius(lin, 1.01 * gm)
    lag = math.radians(m.phase_margin)
    assert perturbed_radius(lin, np.exp(-1j * 0.97 * lag)) < 1
    assert perturbed_radius(lin, np.exp(-1j * 1.03 * lag)) > 1
    # python-control on the state space itself is wrong here (integrators at z = 1 and a
    # near pole-zero cancellation): its gain margin < 1 is refuted by the eigenvalues.
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "falling back to 'frd'" in some versions
        gm_ss = control.stability_margins(L)[0]
    if gm_ss < 1:
        assert perturbed_radius(lin, gm_ss) < 1


@pytest.mark.slow
def test_ctrl_c_during_reproduce_leaves_a_folder_the_next_run_replaces(
    workspace, capsys, monkeypatch
):
    from ehakit import report

    real = report.write_figures

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(report, "write_figures", interrupted)
    code, _, err = run_cli(capsys, "reproduce", "--out", "res", "--ensemble", "none")
    assert code == 130 and "replaces it without --force" in err
    assert json.loads((workspace / "res" / MANIFEST).read_text())["complete"] is False
    monkeypatch.setattr(report, "write_figures", real)
    code, _, err = run_cli(capsys, "reproduce", "--out", "res", "--ensemble", "none")  # no --force
    assert code == 0, err
    assert json.loads((workspace / "res" / MANIFEST).read_text())["complete"] is True
    warned = json.loads((workspace / "res" / "results.json").read_text())["warnings"]
    assert warned and all("esmobc" in w for w in warned)  # ESMOBC at the pump limit


def test_analyze_on_a_controller_that_reads_the_truth_is_a_note_not_a_crash():
    """ORACLE's memory (11 slots) is longer than ESMOBC's steady_memory (3): the sliding
    point ran its compiled step on too short an array and ehakit died with a heap error
    (free(): invalid size, exit 134/139). Non-linearisable controllers are now skipped with
    their reason before any compiled step runs, and a wrong-length memory is refused."""
    from ehakit.analysis import analyze
    from ehakit.analysis.operating import sliding_point

    rig = load_rig("default-rig")
    oracle = ek.make_controller("oracle")
    with pytest.raises(ValueError, match="cannot be linearised"):
        sliding_point(oracle, rig, 0.6, 1.0, 1.0)
    report = analyze(oracle, rig, [load_scenario("fast-light")], n_points=1, sweep=False,
                     scan=False)  # fmt: skip
    assert report.points == [] and any("ORACLE" in n for n in report.notes)
