"""Identification inputs: log formats, bad logs, units, reference kinds, ``excite``."""

from __future__ import annotations

import math

import numpy as np
import pytest
from typer.testing import CliRunner

import ehakit as ek
from ehakit.cli import app
from ehakit.ident.fit import build_problem
from ehakit.ident.logs import Log, LogError, Units, check_plausible, read_log
from ehakit.ident.space import parse_params
from ehakit.params.spec import ParameterError
from ehakit.reference import Chirp, Multisine, Sine, SmoothSteps, reference_at
from ehakit.scenario import Scenario, load_scenario

runner = CliRunner()


def _write(path, header, rows):
    lines = [header] + [",".join(f"{v:.9g}" for v in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    return path


def _good_rows(n=400, ts=1e-3):
    t = np.arange(n) * ts
    y = 0.6 + 0.05 * np.sin(2 * np.pi * 0.5 * t)
    u = 100 * np.cos(2 * np.pi * 0.5 * t)
    return np.column_stack([t, u, y])


def test_generic_csv_units_and_sim_csv(tmp_path, default_rig):
    rows = _good_rows()
    deg = rows.copy()
    deg[:, 2] = np.degrees(rows[:, 2])
    deg[:, 1] = rows[:, 1] * 60 / (2 * math.pi)
    path = _write(tmp_path / "rig.csv", "t,u,y", deg)
    log = read_log(path, Units(angle="deg", command="rpm"))
    assert np.allclose(log.y, rows[:, 2]) and np.allclose(log.u, rows[:, 1])
    assert log.p1 is None and log.sample_time == pytest.approx(1e-3)
    # Units in the header win; a conflicting option is an error naming both.
    path = _write(tmp_path / "hdr.csv", "t [s],u [rpm],y [deg]", deg)
    assert np.allclose(read_log(path).y, rows[:, 2])
    with pytest.raises(LogError, match=r"hdr.csv: column y says its unit is \[deg\]"):
        read_log(path, Units(angle="rad"))
    # Gauge pressure in bar.
    p = np.column_stack([deg, np.full(len(deg), 20.0), np.full(len(deg), 2.0)])
    path = _write(tmp_path / "p.csv", "t,u [rpm],y [deg],p1 [bar g],p2 [bar g]", p)
    log = read_log(path)
    assert log.p1[0] == pytest.approx(20e5 + 101325.0)
    # ehakit's own CSV (simulate --csv).
    scen = load_scenario("fast-light").with_overrides({"duration": 1.0, "eval_window": 1.0})
    res = ek.simulate(ek.make_controller("pid"), scen, default_rig)
    res.to_csv(tmp_path / "sim.csv")
    log = read_log(tmp_path / "sim.csv")
    assert np.allclose(log.y, res["y"]) and np.allclose(log.p2, res["p2"], rtol=1e-8)
    check_plausible(log, default_rig)


def test_parquet_file_and_directory(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    rows = _good_rows(600)
    state = ["faulted"] * 50 + ["running"] * 550
    table = pa.table({"t": rows[:, 0], "ref": rows[:, 2], "y": rows[:, 2], "u": rows[:, 1],
                      "state": state})  # fmt: skip
    pq.write_table(table, tmp_path / "log.parquet")
    log = read_log(tmp_path / "log.parquet")
    assert log.n == 550 and log.t[0] == pytest.approx(0.05)
    chunks = tmp_path / "log_dir"
    chunks.mkdir()
    pq.write_table(table.slice(0, 300), chunks / "chunk-000000.parquet")
    pq.write_table(table.slice(300), chunks / "chunk-000001.parquet")
    assert read_log(chunks).n == 550


@pytest.mark.parametrize(
    ("header", "edit", "message"),
    [
        ("t,y", None, r"bad.csv: missing column u"),
        ("t,u,y", ("nan", 57), r"bad.csv: row 57 \(line 58\): column y is empty, NaN"),
        ("t,u,y", ("back", 120), r"bad.csv: row 120 \(line 121\): time does not increase"),
        ("t,u,y", ("gap", 200), r"bad.csv: row 200 \(line 201\): irregular time step"),
        ("t,u,y,p1", None, r"bad.csv: column p1 without its partner"),
        ("t,u,y", ("text", 9), r"bad.csv: row 9 \(line 10\): column u is empty, NaN or not"),
    ],
)
def test_bad_logs_name_file_and_row(tmp_path, header, edit, message):
    rows = _good_rows()
    if header == "t,y":
        rows = rows[:, [0, 2]]
    if header == "t,u,y,p1":
        rows = np.column_stack([rows, np.full(len(rows), 2e5)])
    path = _write(tmp_path / "bad.csv", header, rows)
    if edit is not None:
        kind, row = edit
        lines = path.read_text().splitlines()
        cells = lines[row].split(",")
        if kind == "nan":
            cells[2] = "nan"
        elif kind == "text":
            cells[1] = "fast"
        elif kind == "back":
            cells[0] = lines[row - 2].split(",")[0]
        elif kind == "gap":
            for i in range(row, len(lines)):
                c = lines[i].split(",")
                c[0] = f"{float(c[0]) + 0.004:.9g}"
                lines[i] = ",".join(c)
            cells = lines[row].split(",")
        lines[row] = ",".join(cells)
        path.write_text("\n".join(lines) + "\n")
    with pytest.raises(LogError, match=message):
        read_log(path)
    # The command prints one error line and exits 2.
    result = runner.invoke(app, ["identify", str(path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 2
    assert "error: " in result.output and "bad.csv" in result.output
    assert not (tmp_path / "o").exists()


def test_units_that_make_the_angle_jump(tmp_path, default_rig):
    rows = _good_rows()
    rows[:, 2] = np.degrees(rows[:, 2]) * 0.2  # degrees read as radians: 7 rad, in travel
    rows[:, 2] += 10 * np.sin(2 * np.pi * 2 * rows[:, 0])  # fast: 0.06 rad per sample
    path = _write(tmp_path / "deg.csv", "t,u,y", rows)
    log = read_log(path)
    with pytest.raises(LogError, match=r"deg.csv: row \d+: angle .* outside the actuator's travel"):
        check_plausible(log, default_rig)
    rows = _good_rows()
    # A small fast motion logged in degrees, read as radians: 31 "rad/s", 4x the pump's.
    rows[:, 2] = 2.0 + 1.0 * np.sin(2 * np.pi * 5 * rows[:, 0])
    path = _write(tmp_path / "jump.csv", "t,u,y", rows)
    with pytest.raises(LogError, match=r"jump.csv: row \d+: the angle jumps by .* more than"):
        check_plausible(read_log(path), default_rig)


def test_log_too_short_for_the_parameters(default_rig):
    rows = _good_rows(1500)
    log = Log("short.csv", rows[:, 0], rows[:, 1], rows[:, 2])
    with pytest.raises(LogError, match=r"short.csv: 1.5 s of log give 8 segments .* 9 parameters"):
        build_problem([log], default_rig, parse_params(None), segment_s=0.2)
    build_problem([log], default_rig, parse_params("Ct,Dp"), segment_s=0.2)


def test_params_option_is_checked():
    with pytest.raises(ParameterError, match="'mass' cannot be identified"):
        parse_params("Ct,mass")
    assert [p.name for p in parse_params("plant.Ct,Ba")] == ["Ct", "Ba"]


def test_sine_reference_is_unchanged():
    ref = Sine(amplitude_deg=20.0, frequency_hz=0.5, phase=-1.2, offset_deg=25.0)
    v = ref.pack()
    assert len(v) == 4
    for t in (0.0, 0.37, 12.5):
        arg = v[1] * t + v[2]
        r, rd, rdd = reference_at(v, t)
        assert r == v[0] * math.sin(arg) + v[3]
        assert rd == v[0] * v[1] * math.cos(arg)
        assert rdd == -v[0] * v[1] * v[1] * math.sin(arg)


@pytest.mark.parametrize(
    "ref",
    [
        Multisine(frequencies_hz=(0.1, 0.4), amplitudes_deg=(8.0, 3.0), phases=(0.3, 1.0)),
        Chirp(amplitude_deg=10.0, f0_hz=0.1, f1_hz=1.0, sweep_s=20.0),
        SmoothSteps(times_s=(1.0, 4.0, 9.0), levels_deg=(10.0, -5.0, 3.0), transition_s=0.5),
    ],
)
def test_reference_kinds_rate_and_acceleration(ref, tmp_path):
    t = np.linspace(0.0, 20.0, 200001)
    r, rd, rdd = ref(t)
    dt = t[1] - t[0]
    inner = slice(5, -5)
    assert np.allclose(np.gradient(r, dt)[inner], rd[inner], atol=1e-4 * np.abs(rd).max())
    assert np.allclose(np.gradient(rd, dt)[inner], rdd[inner], atol=1e-3 * np.abs(rdd).max())
    assert rd[0] == pytest.approx(0.0, abs=1e-9)
    # Scalar calls (the compiled loop's) agree with array calls.
    assert reference_at(ref.pack(), 3.3)[0] == pytest.approx(ref(np.array([3.3]))[0][0])
    from ehakit.ident.excite import scenario_toml

    path = tmp_path / "x.toml"
    path.write_text(scenario_toml(Scenario(reference=ref, duration=20.0, eval_window=5.0)))
    again = load_scenario(path)
    assert np.array_equal(again.reference(t)[0], r)


def test_scenario_reference_kind_errors(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('duration = 5.0\neval_window = 1.0\n[reference]\nkind = "square"\n')
    with pytest.raises(ParameterError, match="kind = 'square' is unknown"):
        load_scenario(path)
    path.write_text(
        'duration = 5.0\neval_window = 1.0\n[reference]\nkind = "multisine"\n'
        "frequencies_hz = [0.1, 0.2]\namplitudes_deg = [1.0]\nphases = [0.0, 0.0]\n"
    )
    with pytest.raises(ParameterError, match="same length"):
        load_scenario(path)


@pytest.mark.parametrize("kind", ["multisine", "chirp", "prbs"])
def test_excite_writes_a_scenario_simulate_runs(tmp_path, kind):
    out = tmp_path / f"{kind}.toml"
    args = ["excite", "--out", str(out), "--kind", kind, "--duration", "8", "--f-min", "0.2"]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    scen = load_scenario(out)
    assert scen.duration == 8.0
    r = scen.reference(np.arange(0, 8, 1e-3))[0]
    assert abs(np.degrees(r).max() - 35.0) <= 15.0 + 1e-6
    assert abs(np.degrees(r).min() - 35.0) <= 15.0 + 1e-6
    csv = tmp_path / "log.csv"
    result = runner.invoke(app, ["simulate", "-c", "pid", "-s", str(out), "--csv", str(csv)])
    assert result.exit_code == 0, result.output
    assert read_log(csv).n == 8000
    # Never overwrites a file, and --force only replaces excite's own.
    assert runner.invoke(app, args).exit_code == 2
    assert runner.invoke(app, [*args, "--force"]).exit_code == 0
    user = tmp_path / "mine.toml"
    user.write_text("# my notes\n")
    result = runner.invoke(app, ["excite", "--out", str(user), "--force"])
    assert result.exit_code == 2 and user.read_text() == "# my notes\n"


def test_excite_refuses_what_the_rig_cannot_do(tmp_path):
    result = runner.invoke(app, ["excite", "--out", str(tmp_path / "a.toml"), "--amplitude", "200"])
    assert result.exit_code == 2 and "outside the rig's usable travel" in result.output
    result = runner.invoke(
        app, ["excite", "--out", str(tmp_path / "b.toml"), "--kind", "chirp", "--f-max", "50"]
    )
    assert result.exit_code == 2 and "deg/s" in result.output


def _runtime_log(path, k, y, u, state):
    """A chunk of `ehakit run`'s log (ehakit.runtime.log.COLUMNS, SI units)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ehakit.runtime.log import COLUMNS

    n = len(k)
    cols = {
        "k": pa.array(k, pa.int64()), "t": pa.array(np.asarray(k) * 1e-3),
        "ref": pa.array(np.zeros(n)), "y": pa.array(y), "u": pa.array(u),
        "u_ctrl": pa.array(u), "state": pa.array(state, pa.int8()),
        "skipped": pa.array(np.zeros(n, np.int32)), "lateness_ms": pa.array(np.zeros(n)),
    }  # fmt: skip
    path.mkdir()
    pq.write_table(pa.table({c: cols[c] for c in COLUMNS if c in cols}), path / "part-0.parquet")


def test_runtime_log_keeps_armed_ticks_and_fills_skipped_ones(tmp_path):
    from ehakit.runtime.supervisor import ARMED, DISARMED

    k = np.arange(600)
    y = 0.5 + 1e-3 * k
    u = np.sin(k / 50.0)
    state = np.where(k < 100, DISARMED, ARMED)
    skipped = (k == 300) | (k == 301)  # two missed deadlines: no row, the rig held u[299]
    unread = k == 400  # a reading that did not arrive: logged as null
    y_logged = np.where(unread, np.nan, y)
    keep = ~skipped
    _runtime_log(tmp_path / "log.parquet", k[keep], y_logged[keep], u[keep], state[keep])
    log = read_log(tmp_path / "log.parquet")
    assert log.t[0] == pytest.approx(0.1) and log.t.size == 500  # armed ticks 100..599
    np.testing.assert_allclose(np.diff(log.t), 1e-3, rtol=1e-9)
    np.testing.assert_allclose(log.u[[200, 201]], u[299])  # held through the skipped ticks
    np.testing.assert_allclose(log.y, y[100:], rtol=1e-12)  # linear angle: interpolation exact
    # Filled-in angles are not measurements: they carry no weight in the fit.
    assert not log.valid[[200, 201, 300]].any() and log.valid.sum() == 497
    # Too many holes: refused, naming the file.
    sparse = np.arange(0, 600, 2)
    _runtime_log(tmp_path / "bad.parquet", sparse, y[sparse], u[sparse], np.full(300, ARMED))
    with pytest.raises(LogError, match=r"bad\.parquet.*skipped"):
        read_log(tmp_path / "bad.parquet")


def test_time_units_header_and_option(tmp_path):
    rows = _good_rows()
    ms = rows.copy()
    ms[:, 0] *= 1e3
    log = read_log(_write(tmp_path / "hdr.csv", "t [ms],u,y", ms))
    assert log.sample_time == pytest.approx(1e-3)
    log = read_log(_write(tmp_path / "opt.csv", "t,u,y", ms), Units(time="ms"))
    assert log.sample_time == pytest.approx(1e-3)
    # Without the unit, a ms column is refused naming the column and the likely cause.
    with pytest.raises(LogError, match=r"opt.csv: column t, rows 1-400: the time step is 1 s.*ms"):
        read_log(tmp_path / "opt.csv")
    minutes = rows.copy()
    minutes[:, 0] /= 60.0  # a 1-kHz log in minutes: 17-µs steps (was refused as too short)
    with pytest.raises(LogError, match=r"min.csv: column t, rows 1-400: .* in minutes"):
        read_log(_write(tmp_path / "min.csv", "t,u,y", minutes))


def test_logs_that_cannot_inform_are_refused(tmp_path, default_rig):
    from ehakit.ident.logs import check_excitation

    rows = _good_rows(3000)
    log = read_log(_write(tmp_path / "good.csv", "t,u,y", rows))
    check_excitation(log, default_rig)  # a moving shaft driven the right way: accepted
    still = rows.copy()
    still[:, 1] = 0.0
    with pytest.raises(LogError, match=r"still.csv: column u, rows 1-3000: the command is const"):
        check_excitation(read_log(_write(tmp_path / "still.csv", "t,u,y", still)), default_rig)
    stuck = rows.copy()
    stuck[:, 2] = 0.6  # the command moves, the angle does not
    with pytest.raises(LogError, match=r"stuck.csv: column y, rows 1-3000: the angle spans 0 "):
        check_excitation(read_log(_write(tmp_path / "stuck.csv", "t,u,y", stuck)), default_rig)
    reversed_ = rows.copy()
    reversed_[:, 1] *= -1
    with pytest.raises(LogError, match=r"rev.csv: column u, rows 1-3000: .* anti-correlated"):
        check_excitation(read_log(_write(tmp_path / "rev.csv", "t,u,y", reversed_)), default_rig)


def test_a_truncated_csv_is_refused(tmp_path):
    path = _write(tmp_path / "cut.csv", "t,u,y", _good_rows())
    text = path.read_text()
    path.write_text(text[:-6])  # the last value loses its last digits and the line end
    with pytest.raises(LogError, match=r"cut.csv: row 400 \(line 401\), column y: the file ends"):
        read_log(path)
    path.write_text(text[: text.rindex(",")])  # cut inside the last row: a field short
    with pytest.raises(LogError, match=r"row 400 \(line 401\) has 2 fields.*truncated"):
        read_log(path)
    path.write_text(text.rstrip("\n"))  # a complete last row without a line end is fine
    assert read_log(path).n == 400


def test_runtime_log_send_times_and_the_command_before_arming(tmp_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from ehakit.runtime.log import COLUMNS
    from ehakit.runtime.supervisor import ARMED, DISARMED

    k = np.arange(300)
    state = np.where(k < 50, DISARMED, ARMED)
    u = np.where(k < 50, 0.0, 5.0 + np.sin(k / 20.0))
    send = np.full(300, 0.4)
    send[120] = np.nan  # a tick without the value: the median
    late = np.zeros(300)
    late[[150, 151]] = 0.3  # two ticks started 0.3 sample late: their readings are not used
    cols = {
        "k": pa.array(k, pa.int64()), "t": pa.array(k * 1e-3), "ref": pa.array(np.zeros(300)),
        "y": pa.array(0.5 + 1e-3 * k), "u": pa.array(u), "u_ctrl": pa.array(u),
        "state": pa.array(state, pa.int8()), "skipped": pa.array(np.zeros(300, np.int32)),
        "lateness_ms": pa.array(late), "send_ms": pa.array(send, mask=np.isnan(send)),
    }  # fmt: skip
    (tmp_path / "log.parquet").mkdir()
    pq.write_table(pa.table({c: cols[c] for c in COLUMNS if c in cols}),
                   tmp_path / "log.parquet" / "part-00000.parquet")  # fmt: skip
    log = read_log(tmp_path / "log.parquet")
    assert log.n == 250 and log.u_before == 0.0
    np.testing.assert_allclose(log.send, 0.4e-3)
    np.testing.assert_array_equal(np.flatnonzero(~log.valid), [100, 101])


def test_excite_proposes_an_experiment_or_says_it_cannot(tmp_path):
    """--for predicts the intervals each candidate design gives on the rig and writes the
    shortest that determines every parameter; if none within --duration does, it says
    which parameters stay undetermined and writes nothing."""
    out = tmp_path / "for.toml"
    args = ["excite", "--out", str(out), "--for", "Ct,Dp", "--rig", "air-friction-rig",
            "--duration", "30", "--f-min", "0.1"]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "proposed: multisine, 30 s" in result.output
    scen = load_scenario(out)
    assert scen.duration == 30.0
    # From the angle alone, the oil's stiffness and its entrained air trade off: no 30-s
    # experiment separates them.
    out2 = tmp_path / "none.toml"
    result = runner.invoke(app, ["excite", "--out", str(out2), "--for", "beta,air_fraction",
                                 "--angle-only", "--rig", "air-friction-rig", "--duration",
                                 "30", "--f-min", "0.1"])  # fmt: skip
    assert result.exit_code == 2, result.output
    assert "no experiment tried makes" in result.output and "angle only" in result.output
    assert not out2.exists()
