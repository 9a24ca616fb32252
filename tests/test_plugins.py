"""User controllers through the plug-in door: docs/controllers.md's code, everywhere a
controller runs, with identical results; registration paths; every bad plug-in case."""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

import ehakit as ek
from ehakit.control import registry
from ehakit.runtime import SimulatedHardware, run_loop
from ehakit.sim.batch import RunSpec, simulate_batch

DOC = Path(__file__).parents[1] / "docs" / "controllers.md"
EHAKIT = str(Path(sys.executable).parent / "ehakit")


def doc_files() -> dict[str, str]:
    """The code blocks of docs/controllers.md marked ``<!-- file: NAME -->``."""
    text = DOC.read_text()
    pattern = r"<!-- file: (\S+) -->\s*```\w*\n(.*?)```"
    return {name: body for name, body in re.findall(pattern, text, flags=re.S)}


@pytest.fixture(scope="module")
def tutorial(tmp_path_factory) -> Path:
    folder = tmp_path_factory.mktemp("tutorial")
    for name, body in doc_files().items():
        (folder / name).write_text(body)
    return folder


@pytest.fixture(scope="module")
def pdff(tutorial):
    return ek.make_controller(f"{tutorial}/my_controller.py:PDFF")


@pytest.fixture(scope="module")
def short():
    return ek.load_scenario("fast-light").with_overrides({"duration": 1.0, "eval_window": 0.5})


def test_the_tutorial_has_a_controller_and_a_study():
    files = doc_files()
    assert set(files) == {"my_controller.py", "study.toml"}
    assert len(files["my_controller.py"].strip().splitlines()) <= 45


def test_user_controller_runs_alike_in_simulate_batch_and_the_real_time_dry_run(pdff, short):
    # table1-low-leak (the default until issue 19): SimulatedHardware has no delay line, so
    # a rig with sensor.delay_samples > 0 (the default's 2) runs differently in the dry run.
    rig = ek.load_rig("table1-low-leak").with_overrides({"sensor.noise_std": 0.0})
    run = ek.simulate(pdff, short, rig)
    assert run.controller.name == "pdff"
    batch = simulate_batch([RunSpec(pdff, short, rig)], keep_logs=True, workers=1)
    np.testing.assert_array_equal(batch.logs[0], run.log)
    assert batch.table.loc[0, "Me_deg"] == run.metrics()["Me_deg"]
    hardware = SimulatedHardware(rig, short.start_angle, short.load_mass)
    log = run_loop(
        pdff, hardware, short.reference, rig.timing.sample_time,
        short.n_steps(rig.timing.sample_time), pump_speed_max=rig.plant.pump_speed_max,
        clock=lambda: 0.0, sleep=lambda s: None,
    )  # fmt: skip
    np.testing.assert_array_equal(log.command, run["u"])
    # It is a real controller: it tracks (PIDVFF-like error, tens of degrees would fail).
    assert run.metrics()["Me_deg"] < 30.0


def test_one_batch_mixes_a_user_controller_with_the_built_ins(pdff, short):
    rig = ek.load_rig("default-rig")
    ctrls = [pdff, ek.make_controller("esmobc"), pdff.with_overrides({"Kp": 3000.0}),
             ek.make_controller("pid")]  # fmt: skip
    batch = simulate_batch([RunSpec(c, short, rig, seed=i) for i, c in enumerate(ctrls)],
                           keep_logs=True)  # fmt: skip
    assert list(batch.table["controller"]) == ["pdff", "esmobc", "pdff", "pid"]
    for i, c in enumerate(ctrls):
        np.testing.assert_array_equal(batch.logs[i], ek.simulate(c, short, rig, seed=i).log)


def test_user_controller_in_a_monte_carlo_study_equals_simulate(tutorial, tmp_path):
    from ehakit.study import execute_study, load_study, read_results
    from ehakit.study.runs import build_runs

    text = (tutorial / "study.toml").read_text()
    short = text.replace("[parameters]", '[parameters]\n"scenario.duration" = 1.0\n'
                         '"scenario.eval_window" = 0.5')  # fmt: skip
    (tutorial / "short.toml").write_text(short)
    study = load_study(tutorial / "short.toml")
    assert [c.name for c in study.controllers] == ["esmobc", "pdff"]
    execute_study(study, tmp_path / "mc", workers=1)
    table = read_results(tmp_path / "mc")
    rows = table[table["controller"] == "pdff"]
    assert len(rows) == 8 and not rows["diverged"].any()
    runs, cols = build_runs(study, 0, study.n_points)
    for _, row in rows.head(2).iterrows():
        spec = runs[cols["run"].index(int(row["run"]))]
        me = ek.simulate(spec.controller, spec.scenario, spec.rig, seed=spec.seed).metrics()
        assert me["Me_deg"] == row["Me_deg"]  # same engine, same inputs: bit for bit


def test_cli_simulate_list_and_reproduce_columns(tutorial, tmp_path):
    target = f"{tutorial}/my_controller.py:PDFF"
    wide = {**os.environ, "COLUMNS": "300"}
    out = subprocess.run([EHAKIT, "list", "-c", target], capture_output=True, text=True,
                         env=wide)  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "pdff" in out.stdout and "observer esmo" in out.stdout
    out = subprocess.run(
        [EHAKIT, "simulate", "-c", target, "-s", "fast-light", "--set",
         "scenario.duration=1", "--set", "scenario.eval_window=0.5", "--json"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert '"controller": "pdff"' in out.stdout


@pytest.mark.slow
def test_reproduce_adds_a_column_for_a_user_controller(tutorial, tmp_path):
    out = subprocess.run(
        [EHAKIT, "reproduce", "--controllers", f"esmobc,{tutorial}/my_controller.py:PDFF",
         "--out", str(tmp_path / "r")],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert out.stdout.count("pdff") >= 3  # one row per scenario table
    assert (tmp_path / "r" / "logs" / "fast-light_pdff.parquet").is_file()


# ----- plain-Python fallback ---------------------------------------------------------------
def _pff_step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    u = settings[1] * (r - y) + settings[2] * rd
    return min(max(u, -settings[0]), settings[0])


@dataclasses.dataclass(frozen=True)
class CompiledPFF(ek.Controller):
    """P plus feed-forward, compiled, no observer."""

    name: ClassVar[str] = "test-pff"
    step = staticmethod(_pff_step)
    observer: ek.Observer | None = None
    Kp: float = ek.spec(2.25e3, 0, 1e7, "1/s", "angle gain")
    Kv: float = ek.spec(115.0, 0, 1e5, "-", "feed-forward gain")


@dataclasses.dataclass(frozen=True)
class PythonPFF(ek.PythonController):
    """P plus feed-forward, plain Python."""

    name: ClassVar[str] = "test-pff-py"
    Kp: float = ek.spec(2.25e3, 0, 1e7, "1/s", "angle gain")
    Kv: float = ek.spec(115.0, 0, 1e5, "-", "feed-forward gain")

    def init(self, y0):
        return None

    def update(self, state, y, ref, ts, truth=None):
        u = self.Kp * (ref[0] - y) + self.Kv * ref[1]
        return min(max(u, -self.u_limit), self.u_limit), state


def test_plain_python_controller_gives_the_compiled_twins_log(short):
    rig = ek.load_rig("default-rig")
    compiled = ek.simulate(CompiledPFF(), short, rig)
    python = ek.simulate(PythonPFF(), short, rig)
    np.testing.assert_array_equal(python.log, compiled.log)  # NaN estimate columns in both
    batch = simulate_batch([RunSpec(PythonPFF(), short, rig), RunSpec(CompiledPFF(), short, rig)])
    assert batch.table.loc[0, "Me_deg"] == batch.table.loc[1, "Me_deg"]


# ----- registration ------------------------------------------------------------------------
def test_register_controller_makes_a_name_and_refuses_a_clash():
    ek.register_controller(CompiledPFF)
    assert isinstance(ek.make_controller("test-pff", Kp=10.0), CompiledPFF)
    ek.register_controller(CompiledPFF)  # the same class again is fine

    @dataclasses.dataclass(frozen=True)
    class Impostor(CompiledPFF):
        name: ClassVar[str] = "esmobc"

    with pytest.raises(ek.PluginError, match="name clash: 'esmobc'"):
        ek.register_controller(Impostor)


def test_every_controller_declares_simulator_only():
    for name in ("esmobc", "pid", "pidvff", "stw"):
        assert ek.make_controller(name).simulator_only is False


def test_truth_reaches_a_simulator_only_controller(short):
    def oracle_step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
        memory[0] = truth[1]  # the true speed
        return settings[1] * (r - truth[0]) + settings[2] * rd

    @dataclasses.dataclass(frozen=True)
    class Oracle(CompiledPFF):
        name: ClassVar[str] = "test-oracle"
        memory_size: ClassVar[int] = 1
        simulator_only: ClassVar[bool] = True
        step = staticmethod(oracle_step)

    rig = ek.load_rig("table1-low-leak")  # measured there (the default until issue 19)
    run = ek.simulate(Oracle(), short, rig)
    assert run.metrics()["Me_deg"] < ek.simulate(CompiledPFF(), short, rig).metrics()["Me_deg"]
    # On a rig (Controller.update without truth) the truth is NaN.
    u, _ = Oracle(u_limit=100.0).update(Oracle().init(0.0), 0.0, (0.0, 0.0, 0.0), 1e-3)
    assert np.isnan(u)


# ----- bad plug-ins ------------------------------------------------------------------------
def _controller(name: str, step, memory_size: int = 1):
    cls = dataclasses.make_dataclass(
        f"Bad_{name.replace('-', '_')}", [("Kp", float, ek.spec(1.0, 0, 10, "-", "gain"))],
        bases=(ek.Controller,), frozen=True,
        namespace={"name": name, "memory_size": memory_size, "step": staticmethod(step),
                   "__module__": __name__},
    )  # fmt: skip
    return cls()


def _too_few(settings, model, memory):
    return 0.0


def _nan(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    return np.nan


def _writes_past(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    memory[2] = 1.0
    return 0.0


def _reads_past(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    return memory[1]


def _untyped(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    return settings.undefined_attribute


@pytest.mark.parametrize(
    ("name", "step", "message"),
    [
        ("bad-args", _too_few, r"controller 'bad-args': step takes 3 arguments"),
        ("bad-nan", _nan, r"controller 'bad-nan': its step returned nan"),
        ("bad-write", _writes_past, r"controller 'bad-write': its step wrote memory\[2\]"),
        ("bad-read", _reads_past, r"controller 'bad-read': its step read memory\[1\]"),
        ("bad-types", _untyped, r"controller 'bad-types': step does not compile"),
    ],
)
def test_a_bad_step_is_refused_with_a_message_naming_it(name, step, message, short):
    with pytest.raises(ek.PluginError, match=message) as info:
        ek.simulate(_controller(name, step), short)
    assert "\n" not in str(info.value) and "Traceback" not in str(info.value)


def test_bad_plugin_files_give_one_error_line(tmp_path):
    broken = tmp_path / "broken.py"
    broken.write_text("import no_such_module_anywhere\n")
    empty = tmp_path / "empty.py"
    empty.write_text("x = 1\n")
    cases = {
        f"{broken}:Mine": "does not import: ModuleNotFoundError",
        f"{empty}:Mine": "defines no 'Mine'",
        f"{tmp_path}/missing.py:Mine": "no such file",
    }
    for target, message in cases.items():
        out = subprocess.run([EHAKIT, "simulate", "-c", target, "-s", "fast-light"],
                             capture_output=True, text=True)  # fmt: skip
        assert out.returncode == 2, out.stderr
        lines = out.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0]


def test_a_step_typed_at_a_python_c_prompt_runs_uncached_with_a_warning():
    code = textwrap.dedent(
        """
        import dataclasses, warnings
        from typing import ClassVar
        import ehakit as ek
        def step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
            return settings[1] * (r - y)
        @dataclasses.dataclass(frozen=True)
        class P(ek.Controller):
            name: ClassVar[str] = "prompt-p"
            step = staticmethod(step)
            Kp: float = 100.0
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            u, _ = P(u_limit=50.0).update(P().init(0.0), 0.0, (0.1, 0.0, 0.0), 1e-3)
        print(u, any("without the disk cache" in str(x.message) for x in w))
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["10.0", "True"]


# ----- entry points ------------------------------------------------------------------------
def test_an_installed_package_appears_through_its_entry_point(tutorial, tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "ehakit_test_pdff").mkdir(parents=True)
    (pkg / "ehakit_test_pdff" / "__init__.py").write_text(
        (tutorial / "my_controller.py").read_text().replace('"pdff"', '"pdff-pkg"')
    )
    (pkg / "pyproject.toml").write_text(textwrap.dedent("""
        [build-system]
        requires = ["setuptools"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "ehakit-test-pdff"
        version = "0.0.1"
        [project.entry-points."ehakit.controllers"]
        pdff-pkg = "ehakit_test_pdff:PDFF"
        broken-pkg = "ehakit_test_pdff:NoSuchClass"
    """))  # fmt: skip
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "install", "--no-deps",
                    str(pkg)], check=True, capture_output=True)  # fmt: skip
    try:
        out = subprocess.run([EHAKIT, "list"], capture_output=True, text=True,
                             env={**os.environ, "COLUMNS": "300"})  # fmt: skip
        assert out.returncode == 0, out.stderr
        assert "pdff-pkg" in out.stdout
        assert "broken-pkg" in out.stderr and "does not import" in out.stderr
        out = subprocess.run(
            [EHAKIT, "simulate", "-c", "pdff-pkg", "-s", "fast-light", "--set",
             "scenario.duration=0.5", "--set", "scenario.eval_window=0.25", "--json"],
            capture_output=True, text=True,
        )  # fmt: skip
        assert out.returncode == 0, out.stderr
        assert '"controller": "pdff-pkg"' in out.stdout
        out = subprocess.run([EHAKIT, "simulate", "-c", "broken-pkg", "-s", "fast-light"],
                             capture_output=True, text=True)  # fmt: skip
        assert out.returncode == 2 and out.stderr.startswith("error: plug-in 'broken-pkg'")
    finally:
        subprocess.run([*pip, "uninstall", "-y", "ehakit-test-pdff"], capture_output=True)
    assert "pdff-pkg" not in registry.CONTROLLERS  # this process never loaded it


# ----- a user observer ---------------------------------------------------------------------
def _lv_correct(settings, model, estimate, y):
    return 0.0


def _lv_predict(settings, model, estimate, y, u, ts):
    e = y - estimate[0]
    estimate[0] += ts * (estimate[1] + settings[0] * e)
    estimate[1] += ts * settings[1] * e
    return 0.0


@dataclasses.dataclass(frozen=True)
class LinearVelocity(ek.Observer):
    """Second-order linear velocity observer (x^1 angle, x^2 speed)."""

    name: ClassVar[str] = "test-lv"
    estimate_size: ClassVar[int] = 2
    estimate_names: ClassVar[tuple[str, ...]] = ("th_hat", "om_hat")
    correct = staticmethod(_lv_correct)
    predict = staticmethod(_lv_predict)
    l1: float = ek.spec(200.0, 0, 1e5, "1/s", "angle gain", lo_open=True)
    l2: float = ek.spec(1e4, 0, 1e9, "1/s²", "speed gain", lo_open=True)


def test_a_user_observer_feeds_a_user_controller(pdff, short):
    ek.register_observer(LinearVelocity)

    def lv_step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
        u = settings[1] * (r - y) + settings[2] * (rd - estimate[1]) + settings[3] * rd
        return min(max(u, -settings[0]), settings[0])

    @dataclasses.dataclass(frozen=True)
    class PDFFLinear(ek.Controller):
        """PDFF on the linear observer."""

        name: ClassVar[str] = "test-pdff-lv"
        uses_observer: ClassVar[str] = "test-lv"
        step = staticmethod(lv_step)
        observer: ek.Observer | None = dataclasses.field(default_factory=LinearVelocity)
        Kp: float = 2.25e3
        Kd: float = 11.5
        Kv: float = 115.0

    ctrl = ek.register_controller(PDFFLinear)()
    rig = ek.load_rig("default-rig")
    run = ek.simulate(ctrl, short, rig)
    assert np.isfinite(run["xh2"]).all() and np.isnan(run["xh3"]).all()  # 2 slots logged
    # The observer's speed estimate follows the true speed, and the loop tracks.
    err = np.abs(run["xh2"][200:] - run["omega"][200:]).mean()
    assert err < 0.2 * np.abs(run["omega"][200:]).mean()
    assert run.metrics()["Me_deg"] < 2 * ek.simulate(pdff, short, rig).metrics()["Me_deg"]
    with pytest.raises(ek.ParameterError, match="reads the 'test-lv' observer's estimate"):
        PDFFLinear(observer=ek.ESMO())
    batch = simulate_batch([RunSpec(ctrl, short, rig)], keep_logs=True)
    np.testing.assert_array_equal(batch.logs[0], run.log)


def _nan_later(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    memory[0] += ts  # time since the start [s]
    return np.nan if memory[0] > 0.5 else settings[1] * (r - y)


def test_a_nan_command_mid_run_stops_it_naming_the_controller(short):
    ctrl = _controller("bad-later", _nan_later)  # passes the 20-sample probe
    with pytest.raises(ek.SimulationError, match="controller 'bad-later'") as info:
        ek.simulate(ctrl, short)
    assert info.value.time == pytest.approx(0.5, abs=2e-3)
    table = simulate_batch([RunSpec(ctrl, short, ek.load_rig())]).table
    assert table.loc[0, "diverged"] and "controller 'bad-later'" in table.loc[0, "reason"]


def test_a_log_without_an_estimate_writes_empty_csv_cells_not_nan(short, tmp_path):
    import pandas as pd

    run = ek.simulate(CompiledPFF(), short)
    assert np.isnan(run["xh1"]).all()
    run.to_csv(tmp_path / "log.csv")
    text = (tmp_path / "log.csv").read_text()
    assert "nan" not in text.lower()
    frame = pd.read_csv(tmp_path / "log.csv")
    assert frame["xh1 [rad]"].isna().all() and frame["u [rad/s]"].notna().all()
    np.testing.assert_allclose(frame["theta [rad]"], run["theta"], rtol=1e-8)
    import pyarrow.parquet as pq

    run.to_parquet(tmp_path / "log.parquet")
    table = pq.read_table(tmp_path / "log.parquet")
    assert table.column("xh1 [rad]").null_count == len(run.time)


def test_reproduce_controllers_option_refuses_bad_lists(tmp_path):
    for value, message in (("esmobc,esmobc", "listed twice"), ("esmobc,,pid", "empty name"),
                           ("esmobc,nosuch", "unknown controller 'nosuch'")):  # fmt: skip
        out = subprocess.run([EHAKIT, "reproduce", "--controllers", value, "--out",
                              str(tmp_path / "r")], capture_output=True, text=True)  # fmt: skip
        assert out.returncode == 2 and message in out.stderr, out.stderr
        assert not (tmp_path / "r").exists()


def test_gain_files_name_a_plugin_by_its_registry_name(tutorial, tmp_path):
    gains = tmp_path / "pdff-gains.toml"
    gains.write_text("[controllers.pdff]\nKp = 3000.0\n")
    out = subprocess.run(
        [EHAKIT, "simulate", "-c", f"{tutorial}/my_controller.py:PDFF", "-s", "fast-light",
         "--gains", str(gains), "--set", "scenario.duration=0.5",
         "--set", "scenario.eval_window=0.25", "--json"],
        capture_output=True, text=True,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert '"Kp": 3000.0' in out.stdout


def test_analysis_sweep_counts_a_period_that_breaks_the_plant_as_unstable(pdff):
    """The tutorial's PD loop at 20 ms breaks the plant within one Newton step of the
    sliding-point search: the Ts sweep counts that as unstable (`ehakit analyze` stopped
    with 'simulation diverged' before)."""
    import math

    from ehakit.analysis.operating import radii_at, sample_time_sweep

    # 2.4 ms measured on table1-low-leak, the default rig until issue 19
    rig, angle, rate = ek.load_rig("table1-low-leak"), math.radians(25.0), 1.0966
    assert radii_at(pdff, rig, angle, rate, 1.0, 0.02) == (math.inf, math.inf)
    grid = np.array([2e-4, 1e-3, 2e-2])
    sweep = sample_time_sweep(pdff, rig, angle, rate, 1.0, ts_grid=grid)
    assert 1e-3 < sweep.ts_max < 2e-2  # 2.4 ms measured
