"""Running studies locally: determinism, chunk independence, safe folders, outputs."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from ehakit import simulate
from ehakit.metrics import INDEXES
from ehakit.params import ParameterError
from ehakit.study import (
    StudyFolderError,
    execute_study,
    finish_montecarlo,
    load_study,
    read_results,
)
from ehakit.study.cli import app
from ehakit.study.runs import build_runs
from ehakit.study.sampling import unit_draws
from ehakit.study.worst import replay, select_worst

# Short runs (1 s, indexes over the last 0.5 s) keep a run near 10 ms. Where the sampled
# reference offset exceeds about 200 deg, the reference climbs past the actuator's upper
# limit (218 deg) within the run and the reverse chamber collapses: ESMOBC tracks it there
# and diverges, so the diverged path is exercised too (about one rig in eight).
SPEC = """\
[montecarlo]
name = "small"
controllers = ["esmobc", "pid"]
scenarios = ["fast-light"]
runs = {runs}
seed = {seed}
sampling = "{sampling}"
chunk_size = {chunk}
keep_worst = 2

[parameters]
"plant.beta" = {{ dist = "uniform", percent = 20 }}
"plant.Af" = {{ dist = "normal", percent = 10, truncate = 3.0 }}
"scenario.load_mass" = {{ dist = "uniform", low = 1.0, high = 21.0 }}
"scenario.reference.offset_deg" = {{ dist = "uniform", low = 100.0, high = 215.0 }}
"sensor.noise_std" = {{ dist = "lognormal", median = 1e-5, sigma = 0.5 }}
"sensor.counts_per_rev" = {{ dist = "choice", values = [4096, 20000] }}
"controller.esmobc.k1" = {{ dist = "uniform", low = 60.0, high = 100.0 }}
"scenario.duration" = 1.0
"scenario.eval_window" = 0.5
"""


def spec_file(tmp_path: Path, name="spec.toml", runs=12, seed=5, sampling="lhs", chunk=4):
    path = tmp_path / name
    path.write_text(SPEC.format(runs=runs, seed=seed, sampling=sampling, chunk=chunk))
    return path


def run(tmp_path, out="out", **kw):
    study = load_study(spec_file(tmp_path, **kw))
    execute_study(study, tmp_path / out, workers=1)
    return study, read_results(tmp_path / out)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """One study run serially, chunk by chunk, reused by several tests."""
    tmp = tmp_path_factory.mktemp("ref")
    study, table = run(tmp)
    return tmp, study, table


def test_rows_are_in_run_order_with_paired_noise_seeds(reference):
    _, study, table = reference
    assert list(table["run"]) == list(range(study.n_runs))
    # Both controllers of a point share the point's parameters and noise seed.
    by_point = table.groupby("point")
    assert (by_point["seed"].nunique() == 1).all()
    assert (by_point["plant.beta"].nunique() == 1).all()
    assert table["seed"].nunique() == study.n_points


def test_diverged_runs_have_nulls_not_nan_in_the_file(reference):
    tmp, _, table = reference
    assert table["diverged"].any() and not table["diverged"].all()
    for path in sorted((tmp / "out" / "chunks").glob("chunk-*.parquet")):
        t = pq.read_table(path)
        diverged = t.column("diverged").to_pylist()
        for name in (*INDEXES, "diverge_time"):
            col = t.column(name)
            values = col.to_pylist()
            # Missing is null; no float NaN is stored.
            assert not any(isinstance(v, float) and v != v for v in values), name
            for d, v in zip(diverged, values, strict=True):
                assert (v is None) == (d if name != "diverge_time" else not d), (name, d, v)
        reasons = t.column("reason").to_pylist()
        assert all((r is None) != d for r, d in zip(reasons, diverged, strict=True))
    # The controller-specific gain is null for PID rows, present for ESMOBC rows.
    k1 = table["controller.esmobc.k1"]
    assert k1[table["controller"] == "pid"].isna().all()
    assert k1[table["controller"] == "esmobc"].notna().all()


def test_same_seed_gives_identical_rows_and_another_seed_does_not(tmp_path, reference):
    _, _, table = reference
    _, again = run(tmp_path, out="again")
    pd.testing.assert_frame_equal(table, again)
    _, other = run(tmp_path, out="other", seed=6)
    assert not np.allclose(other["plant.beta"], table["plant.beta"])


def test_chunking_does_not_change_any_row(tmp_path, reference):
    _, _, table = reference
    _, one_chunk = run(tmp_path, out="whole", chunk=100)
    _, many = run(tmp_path, out="many", chunk=1)
    pd.testing.assert_frame_equal(table, one_chunk)
    pd.testing.assert_frame_equal(table, many)


def test_rows_equal_single_runs_of_the_rebuilt_inputs(reference):
    _, study, table = reference
    runs, cols = build_runs(study, 0, study.n_points)
    for i in (0, 1, 7):
        row = table.iloc[i]
        spec = runs[cols["run"].index(int(row["run"]))]
        if row["diverged"]:
            continue
        m = simulate(spec.controller, spec.scenario, spec.rig, seed=spec.seed).metrics()
        for name in INDEXES:
            assert m[name] == row[name], name  # same engine, same inputs: bit for bit


def test_random_draws_of_a_parameter_do_not_depend_on_the_others(tmp_path):
    a = load_study(spec_file(tmp_path, sampling="random"))
    text = (tmp_path / "spec.toml").read_text().replace('"plant.Af" = {', '"plant.Ba" = {')
    b = load_study(spec_file(tmp_path, name="b.toml", sampling="random"))
    (tmp_path / "b.toml").write_text(text)
    b = load_study(tmp_path / "b.toml")
    da = dict(zip((p.key.text for p in a.random_parameters), unit_draws(a, 0, 12).T, strict=True))
    db = dict(zip((p.key.text for p in b.random_parameters), unit_draws(b, 0, 12).T, strict=True))
    for key in ("plant.beta", "scenario.load_mass", "sensor.noise_std"):
        np.testing.assert_array_equal(da[key], db[key])


def test_latin_hypercube_puts_one_point_in_every_stratum(tmp_path):
    study = load_study(spec_file(tmp_path, runs=50))
    u = unit_draws(study, 0, 50)
    for col in u.T:
        assert sorted(np.floor(col * 50).astype(int)) == list(range(50))
    np.testing.assert_array_equal(unit_draws(study, 10, 20), u[10:20])


def test_existing_folder_is_never_overwritten_without_force(tmp_path, reference):
    tmp, study, _ = reference
    with pytest.raises(StudyFolderError, match="--resume"):
        execute_study(study, tmp / "out")
    stray = tmp_path / "photos"
    stray.mkdir()
    (stray / "cat.jpg").write_bytes(b"x")
    with pytest.raises(StudyFolderError, match="not empty"):
        execute_study(study, stray)
    assert sorted(p.name for p in stray.iterdir()) == ["cat.jpg"]
    # --force writes the study beside the user's file and never touches it.
    execute_study(study, stray, force=True, workers=1)
    assert (stray / "cat.jpg").read_bytes() == b"x" and (stray / "manifest.json").is_file()


def test_force_replaces_a_study_and_resume_refuses_a_changed_spec(tmp_path):
    study = load_study(spec_file(tmp_path, runs=4))
    execute_study(study, tmp_path / "o", workers=1)
    changed = load_study(spec_file(tmp_path, runs=4, seed=9))
    with pytest.raises(StudyFolderError, match="different study"):
        execute_study(changed, tmp_path / "o", resume=True)
    report = execute_study(changed, tmp_path / "o", force=True, workers=1)
    assert report.computed == [0] and report.skipped == []
    assert read_results(tmp_path / "o")["seed"].nunique() == 4


def test_resume_computes_only_the_missing_chunks(tmp_path, reference):
    _, _, table = reference
    study = load_study(spec_file(tmp_path))
    out = tmp_path / "r"
    execute_study(study, out, workers=1)
    chunks = sorted((out / "chunks").glob("chunk-*.parquet"))
    chunks[1].unlink()
    # A resumed run killed (SIGKILL) halfway through writing chunk 1: its temporary stays.
    code = textwrap.dedent(f"""
        import os, signal
        from ehakit.outdir import atomic_path, output_folder
        from ehakit.study.store import STUDY_OUTPUTS
        with output_folder({str(out)!r}, "montecarlo", resume=True, planned=STUDY_OUTPUTS,
                           can_resume=True):
            with atomic_path({str(chunks[1])!r}) as tmp:
                tmp.write_bytes(b"half a file")
                os.kill(os.getpid(), signal.SIGKILL)
    """)
    assert subprocess.run([sys.executable, "-c", code]).returncode == -9
    assert len(list((out / "chunks").glob(".*ehakit-tmp*"))) == 1
    before = {p.name: p.stat().st_mtime_ns for p in chunks if p.exists()}
    report = execute_study(study, out, resume=True, workers=1)
    assert report.computed == [1] and report.skipped == [0, 2]
    assert {p.name: p.stat().st_mtime_ns for p in chunks if p.name in before} == before
    assert not list((out / "chunks").glob(".*ehakit-tmp*"))  # the killed run's temporary
    pd.testing.assert_frame_equal(read_results(out), table)


def test_summary_matches_the_table_and_is_strict_json(reference):
    tmp, study, table = reference
    from ehakit.study.execute import ExecutionReport
    from ehakit.study.store import StudyFolder

    folder = StudyFolder(tmp / "out")
    outcome = finish_montecarlo(study, ExecutionReport(folder=folder), figures=False)
    summary = json.loads((tmp / "out" / "summary.json").read_text())  # strict: no NaN
    assert summary == json.loads(json.dumps(outcome.summary))
    for g in summary["groups"]:
        part = table[table["controller"] == g["controller"]]
        ok = part.loc[~part["diverged"], "Me_deg"].to_numpy()
        assert g["runs"] == len(part)
        assert g["divergence_rate"] == part["diverged"].mean()
        assert g["indexes"]["Me_deg"]["median"] == np.median(ok)
        assert g["indexes"]["Me_deg"]["p95"] == np.percentile(ok, 95)
        assert g["indexes"]["Me_deg"]["worst"] == ok.max()
        assert set(g["sensitivity"]) >= {"plant.beta", "scenario.load_mass"}
    csv = pd.read_csv(tmp / "out" / "summary.csv")
    assert len(csv) == 2 * len(INDEXES)


def test_worst_runs_replay_to_the_rows_they_came_from(reference):
    _, study, table = reference
    from ehakit.study.store import StudyFolder

    folder = StudyFolder(reference[0] / "out")
    rows = select_worst(folder, study, 3)
    assert len(rows) == 6
    for ctrl, part in rows.groupby("controller"):
        full = table[table["controller"] == ctrl]
        if full["diverged"].any():
            assert part["diverged"].iloc[0]  # a diverged run ranks first
            first = full.loc[full["diverged"], "diverge_time"].min()
            assert part["diverge_time"].iloc[0] == first
    for worst in replay(study, rows):
        row = table.set_index("run").loc[int(worst.row["run"])]
        if row["diverged"]:
            # The replayed log ends at the failing sample, at the recorded time.
            ts = worst.result.rig.timing.sample_time
            assert len(worst.result.log) * ts == pytest.approx(row["diverge_time"], rel=1e-12)
        else:
            m = worst.result.metrics()
            assert all(m[n] == row[n] for n in INDEXES)


def test_cli_montecarlo_writes_every_output_and_refuses_a_second_run(tmp_path):
    spec = spec_file(tmp_path, runs=6, chunk=3)
    out = tmp_path / "cli"
    runner = CliRunner()
    result = runner.invoke(app, ["montecarlo", str(spec), "--out", str(out), "-j", "2"])
    assert result.exit_code == 0, result.output
    assert "median" in result.output and "esmobc" in result.output
    assert "fast-light" in result.output and "…" not in result.output  # names not cut
    for name in ("summary.json", "summary.csv", "manifest.json", "spec.toml", "worst/worst.json"):
        assert (out / name).is_file(), name
    figures = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert "distribution-fast-light.png" in figures
    assert "distribution-fast-light-logcount.png" in figures
    assert "sensitivity-fast-light.png" in figures
    assert "worst-esmobc-fast-light.png" in figures
    again = runner.invoke(app, ["montecarlo", str(spec), "--out", str(out)])
    assert again.exit_code == 2 and "--resume" in again.output
    resumed = runner.invoke(app, ["montecarlo", str(spec), "--out", str(out), "--resume"])
    assert resumed.exit_code == 0 and "already done 2" in resumed.output


def test_cli_reports_spec_errors_with_exit_code_2(tmp_path):
    spec = tmp_path / "bad.toml"
    spec.write_text(SPEC.format(runs=0, seed=1, sampling="lhs", chunk=1))
    result = CliRunner().invoke(app, ["montecarlo", str(spec), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "runs" in result.output and "out of range" in result.output
    assert not (tmp_path / "o").exists()


def test_sweep_writes_maps_with_divergence_and_csv_without_nan(tmp_path):
    spec = tmp_path / "sweep.toml"
    spec.write_text(
        """\
[sweep]
name = "offset-load"
rig = "air-friction-rig"  # where 210 deg diverges within 1 s (pump limit 3000 rad/s)
controllers = ["esmobc"]
scenarios = ["fast-light"]
chunk_size = 4

[sweep.x]
key = "scenario.reference.offset_deg"
values = [25.0, 100.0, 190.0, 210.0]

[sweep.y]
key = "scenario.load_mass"
start = 1.0
stop = 21.0
num = 3

[parameters]
"scenario.duration" = 1.0
"scenario.eval_window" = 0.5
"""
    )
    out = tmp_path / "sw"
    result = CliRunner().invoke(app, ["sweep", str(spec), "--out", str(out)], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    # The 80-column console table cuts no name (folds long cells instead of "…").
    assert "fast-light" in result.output and "esmobc" in result.output
    assert "…" not in result.output
    csv_text = (out / "sweep.csv").read_text()
    assert "nan" not in csv_text.lower()
    frame = pd.read_csv(out / "sweep.csv")
    assert len(frame) == 12
    # x varies fastest; the highest offset drives the reference past the actuator's range.
    assert list(frame["scenario.reference.offset_deg"][:4]) == [25.0, 100.0, 190.0, 210.0]
    high = frame["scenario.reference.offset_deg"] == 210.0
    assert frame.loc[high, "diverged"].all() and not frame.loc[~high, "diverged"].any()
    assert (out / "figures" / "map-esmobc-fast-light.png").is_file()


def test_inputs_the_engine_refuses_stop_the_study_naming_the_point(tmp_path):
    # With amplitude 180 deg the reference starts at offset - 180 < -120 deg, outside the
    # actuator's range: the engine refuses to pack those runs. The first grid row (the
    # points checked when the spec loads) is fine, so only running the chunk finds them.
    spec = tmp_path / "refused.toml"
    spec.write_text(
        """\
[sweep]
controllers = ["esmobc"]
scenarios = ["fast-light"]
chunk_size = 9

[sweep.x]
key = "scenario.reference.offset_deg"
start = 25.0
stop = 33.0
num = 9

[sweep.y]
key = "scenario.reference.amplitude_deg"
values = [20.0, 180.0]

[parameters]
"scenario.duration" = 1.0
"scenario.eval_window" = 0.5
"""
    )
    study = load_study(spec)
    report = None
    with pytest.raises(
        ParameterError, match=r"point 9 \(esmobc, fast-light; .*amplitude_deg = 180"
    ):
        report = execute_study(study, tmp_path / "o", workers=1)
    assert report is None
    # The chunk before the refused one is on disk; resuming after a fix is the user's call.
    assert read_results(tmp_path / "o")["point"].tolist() == list(range(9))


def test_sweep_spec_given_to_montecarlo_is_refused(tmp_path):
    spec = Path(__file__).resolve().parents[1] / "examples/studies/omega-vs-sample-time.toml"
    with pytest.raises(ParameterError, match="ehakit sweep"):
        load_study(spec, kind="montecarlo")
