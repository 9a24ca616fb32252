"""ehakit tune: gain files, search space, variations, stability rejection, search, resume."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import ehakit as ek
from ehakit.params.spec import ParameterError
from ehakit.tuning import (
    Objective,
    StabilityRules,
    TuneSettings,
    Weights,
    check_observer,
    default_space,
    load_gains,
    run_search,
    sample_variations,
    score,
    tune,
    write_gains,
)
from ehakit.tuning.driver import (
    build_problem,
    load_state,
    make_objective,
    paths,
    preflight,
    prepare_out,
)
from ehakit.tuning.space import L_RATIO, Gain, SearchSpace, paper_controller
from ehakit.tuning.stability import observer_slopes
from ehakit.tuning.variations import HOLDOUT_STREAM, TUNE_STREAM

# A short problem: fast-light cut to 3 s (last 2 s scored), the nominal rig and one
# variation, six candidates per generation. Each candidate costs three 3-s runs.
SHORT = {
    "rig": "air-friction-rig",  # the rig these numbers were measured on (the default before #15)
    "n_variations": 2,
    "holdout": 1,
    "popsize": 6,
    "scenarios": ("fast-light",),
    "scenario_overrides": {"fast-light": {"duration": 3.0, "eval_window": 2.0}},
}
BAD_START = {"k1": 10.0, "k2": 60.0}  # far too soft: several degrees of error


@pytest.fixture(scope="module")
def short_objective():
    problem = build_problem(TuneSettings("esmobc", budget=1, **SHORT))
    return problem, make_objective(problem, None, None)


# ----- gain files -------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("name", "values"),
    [
        ("esmobc", {"k1": 91.234567891, "T2": 1 / 300, "observer.eta": 2.7, "observer.eps": 7e-3}),
        ("pid", {"Kp": 1 / 3, "Ki": 1234.5, "Tf": 3.3e-4}),
        ("pidvff", {"Kv": 381.7, "gain_units": "deg-rpm"}),
        ("stw", {"l1": 2e3, "l2": math.pi, "u_limit": 140.0}),
    ],
)
def test_gain_file_round_trips_bit_for_bit(tmp_path, name, values):
    ctrl = ek.make_controller(name, **values)
    path = write_gains(tmp_path / "g.toml", ctrl, {"rig": "x", "J": 1.5})
    loaded = load_gains(path)
    assert list(loaded) == [name]
    assert loaded[name] == ctrl  # dataclass equality: every field, floats exactly


def test_gain_file_holds_several_controllers_and_a_changed_model(tmp_path):
    a = ek.make_controller("esmobc", **{"model.Ct": 1.5e-12})
    b = ek.make_controller("stw", l2=99.0)
    path = write_gains(tmp_path / "g.toml", [a, b])
    text = path.read_text()
    assert "[controllers.esmobc.model]" in text and "[controllers.stw.model]" not in text
    assert load_gains(path) == {"esmobc": a, "stw": b}


def test_partial_gain_file_keeps_paper_values_and_later_files_win(tmp_path):
    (tmp_path / "a.toml").write_text("[controllers.pid]\nKp = 5000.0\n")
    (tmp_path / "b.toml").write_text("[controllers.pid]\nKi = 7.0\n")
    assert load_gains(tmp_path / "a.toml")["pid"] == ek.make_controller("pid", Kp=5000.0)
    assert load_gains(tmp_path / "a.toml", tmp_path / "b.toml")["pid"].Ki == 7.0


@pytest.mark.parametrize(
    ("text", "words"),
    [
        ("[controllers.pid]\nKq = 1.0\n", "Kq"),
        ("[controllers.nope]\nk1 = 1.0\n", "nope"),
        ("[controllers.esmobc.filter]\nT1 = 1.0\n", "filter"),
        ("[gains]\nk1 = 1.0\n", "gains"),
    ],
)
def test_bad_gain_file_names_the_problem(tmp_path, text, words):
    (tmp_path / "g.toml").write_text(text)
    with pytest.raises(ParameterError, match=words):
        load_gains(tmp_path / "g.toml")


def test_controller_from_gains_names_a_missing_controller(tmp_path):
    from ehakit.tuning import controller_from_gains

    path = write_gains(tmp_path / "g.toml", ek.make_controller("pid", Kp=1.0))
    assert controller_from_gains("PID", path).Kp == 1.0
    with pytest.raises(ParameterError, match=r"controllers\.stw.*holds: pid"):
        controller_from_gains("stw", path)


def test_gain_file_is_not_overwritten_without_force(tmp_path):
    ctrl = ek.make_controller("pid")
    write_gains(tmp_path / "g.toml", ctrl)
    with pytest.raises(FileExistsError):
        write_gains(tmp_path / "g.toml", ctrl)
    write_gains(tmp_path / "g.toml", ctrl, force=True)


# ----- space, variations, score -----------------------------------------------------------
@pytest.mark.parametrize("name", ["esmobc", "pid", "pidvff", "stw"])
def test_space_is_log_scaled_and_contains_the_paper_gains(name):
    space = default_space(name)
    paper = space.of(ek.make_controller(name))
    z = space.to_unit(paper)
    assert np.all((z > 0) & (z < 1))
    back = space.values(z)
    for k, v in paper.items():
        assert back[k] == pytest.approx(v, rel=1e-12)  # log/exp round trip
    g = space.gains[0]
    assert g.from_unit(0.5) == pytest.approx(math.sqrt(g.lo * g.hi), rel=1e-12)
    rebuilt = space.build(ek.make_controller(name), z)
    for k, v in space.of(rebuilt).items():
        assert v == pytest.approx(paper[k], rel=1e-12)


def test_esmo_is_searched_as_L_over_omega():
    space = default_space("esmobc")
    z = space.to_unit({**space.of(ek.make_controller("esmobc")), L_RATIO: 3.0,
                       "observer.omega": 100.0, "observer.eps": 0.01})  # fmt: skip
    over = space.overrides(z)
    assert L_RATIO not in over
    assert over["observer.eta"] == pytest.approx(3.0 * 100.0 * 0.01, rel=1e-12)  # L = 300


def test_variations_are_reproducible_bounded_and_held_out_sets_disjoint():
    a = sample_variations(6, seed=3, stream=TUNE_STREAM, include_nominal=True)
    b = sample_variations(6, seed=3, stream=TUNE_STREAM, include_nominal=True)
    h = sample_variations(6, seed=3, stream=HOLDOUT_STREAM)
    assert a == b
    assert all(f == 1.0 for _, f in a[0].factors)
    factors = np.array([[f for _, f in v.factors] for v in a[1:] + h])
    assert factors.min() >= 0.8 and factors.max() <= 1.2
    assert not {v.seed for v in a} & {v.seed for v in h}
    assert not {v.factors for v in a} & {v.factors for v in h}


def test_variation_scales_rig_and_load():
    v = sample_variations(2, seed=0)[1]
    f = dict(v.factors)
    rig = ek.load_rig("air-friction-rig")
    scen = ek.load_scenario("slow-heavy")
    assert v.rig(rig).plant.beta == pytest.approx(rig.plant.beta * f["plant.beta"], rel=1e-15)
    assert v.scenario(scen).load_mass == pytest.approx(21.0 * f["scenario.load_mass"])


def test_score_of_the_paper_esmobc_is_25_5():
    ones = {s: {"Me": 1.0, "mu": 1.0, "tv": 1.0} for s in ("a", "b", "c")}
    # 3 (2 + 10 ((1 - 0.45) + (1 - 0.95) + (1 - 0.95)))
    assert score(ones, Weights()) == pytest.approx(25.5, rel=1e-12)
    inside = {"a": {"Me": 0.4, "mu": 0.9, "tv": 0.9}}
    assert score(inside, Weights()) == pytest.approx(1.3, rel=1e-12)  # no hinge active


# ----- stability constraint ---------------------------------------------------------------
def test_observer_with_L_below_9w_over_8_is_rejected_without_simulating(short_objective):
    problem, obj = short_objective
    rules = StabilityRules()
    slopes = observer_slopes(problem.paper.model, problem.tune_scenarios, problem.rig)
    paper = problem.paper.observer
    assert check_observer(paper, slopes, 1e-3, rules).ok  # L = 250 > 1.25 * 135
    # eps = 16 mrad: L = 125 1/s < 9 w / 8 = 135 1/s, the Routh bound of s^4 + L (s + w)^3.
    low = problem.paper.with_overrides({"observer.eps": 0.016}).observer
    check = check_observer(low, slopes, 1e-3, rules)
    assert not check.ok and "boundary layer unstable" in check.reason
    # The shipped space cannot express it (L/omega >= 1.45); a space over eps alone can.
    space = SearchSpace("esmobc", (Gain("observer.eps", 1e-4, 1.0, "rad"),))
    eps_obj = Objective(space, problem.paper, problem.rig, problem.tune_scenarios,
                        problem.variations, refs=obj.refs)  # fmt: skip
    ev = eps_obj.evaluate([space.to_unit({"observer.eps": 0.016})])[0]
    assert ev.status == "rejected" and ev.J is None and ev.f >= 1e6
    assert eps_obj.simulated_runs == 0


def test_observer_too_fast_for_the_sampling_time_is_rejected(short_objective):
    problem, _ = short_objective
    slopes = observer_slopes(problem.paper.model, problem.tune_scenarios, problem.rig)
    # L = 20 / 1e-3 = 2e4 1/s: the 10-substep Euler update is stable only up to ~1.0 ms.
    fast = problem.paper.with_overrides({"observer.eta": 20.0, "observer.eps": 1e-3}).observer
    check = check_observer(fast, slopes, 1e-3, StabilityRules())
    assert not check.ok and "1.5 Ts" in check.reason


def test_huge_gains_are_rejected_after_simulation(short_objective):
    problem, obj = short_objective
    space = problem.space
    # Without the linearised-loop rule, so that the simulation rules are what rejects.
    sim_only = Objective(space, problem.paper, problem.rig, problem.tune_scenarios,
                         problem.variations, StabilityRules(linear_loop=False),
                         refs=obj.refs)  # fmt: skip
    corner = {**space.of(problem.paper), "k1": 800.0, "k2": 5050.0, "k3": 300.0}
    ev = sim_only.evaluate([space.to_unit(corner)])[0]
    assert ev.status == "unstable" and "pump limit" in ev.reason and ev.f >= 1e6
    # PID with Kp = 1e8: a relay between the pump limits (tune's ten-step ESMO monitors it).
    pid = paper_controller("pid")
    wide = SearchSpace("pid", (Gain("Kp", 1.0, 1e10, "u/e"),))
    pobj = Objective(wide, pid, problem.rig, problem.tune_scenarios, problem.variations,
                     StabilityRules(linear_loop=False), refs=obj.refs)  # fmt: skip
    ev = pobj.evaluate([wide.to_unit({"Kp": 1e8})])[0]
    assert ev.status == "unstable" and ev.J is None


# Found by a first tuning run without the linearised-loop rule: tracks the sines well but
# its loop at standstill is linearly unstable (radius ~1.004 at 1.5 ms; the paper's 0.9992).
UNSTABLE_AT_STANDSTILL = {
    "k1": 97.757, "k2": 911.57, "k3": 203.1, "T1": 0.042139, "T2": 0.0029608,
    "observer.omega": 72.849, L_RATIO: 3.6117, "observer.eps": 0.028657,
}  # fmt: skip


def test_linearised_loop_rule_rejects_what_the_paper_gains_do_not_lose(short_objective):
    problem, obj = short_objective
    rule = obj.loop_rule
    assert rule.points  # the paper ESMOBC is linearly stable at some sliding points
    assert rule.check(problem.paper).ok
    runs = obj.simulated_runs
    ev = obj.evaluate([problem.space.to_unit(UNSTABLE_AT_STANDSTILL)])[0]
    assert ev.status == "rejected" and "linearised loop unstable" in ev.reason
    assert obj.simulated_runs == runs  # rejected by the analysis, never simulated


def test_paper_gains_are_accepted_and_score_8_5_on_one_scenario(short_objective):
    problem, obj = short_objective
    ev = obj.evaluate([problem.space.to_unit(problem.space.of(problem.paper))])[0]
    assert ev.status == "ok"
    # The yardstick is this very controller on these very runs: ratios are 1 and
    # J = 2 + 10 (0.55 + 0.05 + 0.05). Not to the last bit: the unit-cube round trip
    # (log, exp, eta = (L/omega) omega eps) moves the gains by ~1e-16, which the loop's
    # chattering amplifies to ~1e-11 in the indexes.
    assert pytest.approx(8.5, rel=1e-9) == ev.J


# ----- search and resume ------------------------------------------------------------------
def test_search_improves_on_a_bad_start(tmp_path):
    settings = TuneSettings("esmobc", budget=13, start=BAD_START, **SHORT)
    prepare_out(tmp_path, "esmobc", False, False)
    state, _, _ = run_search(settings, tmp_path)
    assert state.start["status"] == "ok"
    assert state.evaluations == 13 and state.generation == 3
    # The start tracks with several degrees of error (J in the hundreds); two generations
    # of CMA-ES must at least halve J (they typically find J < 10).
    assert state.best["J"] < 0.5 * state.start["J"]


def test_resume_continues_from_the_checkpoint_without_reevaluating(tmp_path, monkeypatch):
    one, two = tmp_path / "one", tmp_path / "two"
    base = {"start": BAD_START, **SHORT}
    # Uninterrupted: 1 + 3 generations of 6.
    prepare_out(one, "esmobc", False, False)
    full, _, _ = run_search(TuneSettings("esmobc", budget=19, **base), one)
    # Interrupted after 2 generations, then resumed with the larger budget.
    prepare_out(two, "esmobc", False, False)
    run_search(TuneSettings("esmobc", budget=13, **base), two)
    seen = []
    original = Objective.evaluate

    def counting(self, zs, progress=None, generation=-1):
        seen.append((generation, len(zs)))
        return original(self, zs, progress, generation)

    monkeypatch.setattr(Objective, "evaluate", counting)
    prepare_out(two, "esmobc", True, False)
    resumed, _, _ = run_search(TuneSettings("esmobc", budget=19, **base), two, resume=True)
    assert seen == [(3, 6)]  # only the new generation; the yardstick is read, not rerun
    assert resumed.evaluations == 19
    assert [h["gen_best_f"] for h in resumed.history] == [h["gen_best_f"] for h in full.history]
    assert resumed.best == full.best
    lines = paths(two, "esmobc")["evaluations"].read_text().splitlines()
    assert len(lines) == 19
    assert load_state(paths(two, "esmobc")["checkpoint"]).generation == 4


def test_resume_refuses_changed_settings_and_missing_checkpoint(tmp_path):
    with pytest.raises(FileNotFoundError):
        prepare_out(tmp_path, "esmobc", True, False)
    prepare_out(tmp_path, "esmobc", False, False)
    run_search(TuneSettings("esmobc", budget=1, **SHORT), tmp_path)
    with pytest.raises(ValueError, match="seed"):
        run_search(TuneSettings("esmobc", budget=7, seed=5, **SHORT), tmp_path, resume=True)
    # The CLI's preflight says the same before any work, and accepts a larger budget.
    with pytest.raises(ValueError, match="seed"):
        preflight(TuneSettings("esmobc", budget=7, seed=5, **SHORT), tmp_path, True, False)
    preflight(TuneSettings("esmobc", budget=99, **SHORT), tmp_path, True, False)
    with pytest.raises(FileExistsError):
        preflight(TuneSettings("esmobc", budget=1, **SHORT), tmp_path, False, False)
    with pytest.raises(FileExistsError, match="--force"):
        prepare_out(tmp_path, "esmobc", False, False)
    # With --force it no longer deletes by name: the output-folder rule (tune_folder) deletes
    # only the files ehakit recorded writing (tests/test_reliability.py).
    prepare_out(tmp_path, "esmobc", False, True)
    assert paths(tmp_path, "esmobc")["checkpoint"].exists()


def test_tune_writes_loadable_gains_and_a_nan_free_report(tmp_path):
    settings = TuneSettings("esmobc", budget=7, start=BAD_START, **SHORT)
    outcome = tune(settings, tmp_path, loop_info=False)
    files = outcome.files
    tuned = load_gains(files["gains"])["esmobc"]
    assert tuned == outcome.controller

    def no_nan(text):
        raise AssertionError(f"{text} in a result file")

    doc = json.loads(files["report_json"].read_text(), parse_constant=no_nan)
    assert doc["holdout_scenarios"][0]["duration"] == 3.0
    held = {v["seed"] for v in doc["holdout_variations"]}
    assert not held & {v["seed"] for v in doc["tuning_variations"]}
    assert "| Me [deg] |" in files["report_md"].read_text()
    summary = json.loads((tmp_path / "summary.json").read_text(), parse_constant=no_nan)
    assert summary["rows"][0]["controller"] == "esmobc"
    with pytest.raises(FileExistsError):
        tune(settings, tmp_path, loop_info=False)


def test_cli_refuses_to_overwrite_and_shows_help(tmp_path):
    import typer
    from typer.testing import CliRunner

    from ehakit.tuning.cli import tune_command

    app = typer.Typer()
    app.command("tune")(tune_command)
    app.command("noop")(lambda: None)  # a second command keeps "tune" a subcommand
    runner = CliRunner()
    res = runner.invoke(app, ["tune", "--help"])
    assert res.exit_code == 0 and "--resume" in res.output
    paths(tmp_path, "pid")["gains"].write_text("")
    res = runner.invoke(app, ["tune", "-c", "pid", "--out", str(tmp_path), "--budget", "1"])
    assert res.exit_code == 2
    res = runner.invoke(app, ["tune", "-c", "nope", "--out", str(tmp_path)])
    assert res.exit_code == 2


# ----- a user's controller from a plain file ----------------------------------------------
USER_CONTROLLER = '''
from dataclasses import dataclass
from typing import ClassVar

import ehakit as ek
from ehakit.tuning.space import Gain


def pff_step(settings, model, memory, estimate, truth, y, r, rd, rdd, ts, v):
    u = settings[1] * (r - y) + settings[2] * rd
    return min(max(u, -settings[0]), settings[0])


@dataclass(frozen=True)
class PFF(ek.Controller):
    name: ClassVar[str] = "pff"
    step = staticmethod(pff_step)
    observer: ek.Observer | None = None

    Kp: float = ek.spec(60.0, 0, 1e7, "1/s", "angle error gain")
    Kv: float = ek.spec(0.0, 0, 1e5, "-", "rate feed-forward gain")

    @classmethod
    def search_space(cls):
        return (Gain("Kp", 10.0, 1e4, "1/s", "angle gain"), Gain("Kv", 0.1, 100.0, "-", "ff"))
'''


def test_tune_takes_a_controller_from_a_file_and_its_gains_run(tmp_path):
    path = tmp_path / "user_pff.py"
    path.write_text(USER_CONTROLLER)
    spec = f"{path}:PFF"
    settings = TuneSettings(spec, budget=7, **SHORT)
    outcome = tune(settings, tmp_path / "out", loop_info=False)
    gains = outcome.files["gains"]
    tuned = load_gains(gains)["pff"]
    assert tuned == outcome.controller and tuned.Kp != 60.0
    # Files are named by the registry name; the report keeps the spec the user gave. The
    # declared default Kv = 0 lies outside the space: the report's ratio cell says n/a.
    assert gains.name == "pff-tuned.toml"
    doc = json.loads(outcome.files["report_json"].read_text())
    assert doc["controller"] == spec
    assert doc["search"]["best_J"] <= doc["search"]["start_J"]
    assert "| Kv | - | 0.1 .. 100 | 0 |" in outcome.files["report_md"].read_text()
    # The gain file is what simulate --gains reads back for the same file's controller.
    from typer.testing import CliRunner

    from ehakit.cli import app

    scen = ["-s", "fast-light", "--set", "scenario.duration=1", "--set", "scenario.eval_window=1"]
    run = CliRunner().invoke(app, ["simulate", "-c", spec, *scen, "--gains", str(gains), "--json"])
    assert run.exit_code == 0, run.output
    assert json.loads(run.output)["metadata"]["controller"]["Kp"] == tuned.Kp
