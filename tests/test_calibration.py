"""Calibration: parameter space, cells, objective, search with checkpoint/resume, outputs.

Everything runs on short scenarios (a few seconds simulated) so the suite stays fast on two
shared cores; the shipped preset is checked against its own recorded provenance.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
import shutil

import numpy as np
import pytest

import ehakit as ek
from ehakit.calibration import (
    CATALOGUE,
    DEFAULT_FIT,
    PENALTY_RATIO,
    Budget,
    CalibrationSetup,
    Cell,
    Objective,
    ParameterSpace,
    fit_cells,
    log_ratio,
    paper_cells,
    run_search,
    score,
)
from ehakit.calibration.driver import CHECKPOINT, EVALUATIONS, ResumeError
from ehakit.calibration.objective import plausibility_penalty
from ehakit.calibration.report import evaluate_outcome, plausibility, preset_toml, write_outputs
from ehakit.params.rig import PlantParams

TRUE = {"plant.Dp": 4.0e-8, "plant.Ct": 1.5e-12}


def short_scenarios() -> dict[str, ek.Scenario]:
    """All three scenarios cut short: slow ones at 0.25 Hz so a period fits in 4 s."""
    slow = {"duration": 15.0, "eval_window": 10.0, "reference.frequency_hz": 0.1}
    return {
        "slow-light": ek.load_scenario("slow-light").with_overrides(slow),
        "slow-heavy": ek.load_scenario("slow-heavy").with_overrides(slow),
        "fast-light": ek.load_scenario("fast-light").with_overrides(
            {"duration": 3.0, "eval_window": 2.0}
        ),
    }


def two_parameter_space() -> ParameterSpace:
    """Pump displacement and leakage, with starts away from the truth used below."""
    return ParameterSpace(
        [
            dataclasses.replace(CATALOGUE["plant.Dp"], start=2.0e-8),
            dataclasses.replace(CATALOGUE["plant.Ct"], start=4.0e-12),
        ]
    )


def synthetic_cells(values: dict[str, float], controllers=("pid",)) -> list[Cell]:
    """Fit cells whose 'paper' values are the twin's own indexes at ``values``."""
    scen = short_scenarios()
    template = [
        Cell(t, s, c, i, 1.0, "fit")
        for t, s in ((2, "slow-light"), (4, "fast-light"))
        for c in controllers
        for i in ("Me", "mu", "sigma")
    ]
    base = ek.load_rig(CalibrationSetup.base_rig)  # the rig setup_for's search starts from
    obj = Objective(two_parameter_space(), base, "rad-rad/s", template, scenarios=scen)
    (res,) = obj.simulate([values], peaks=False)
    assert not res.diverged
    return [dataclasses.replace(c, paper=res.sims[c.key]) for c in template]


def setup_for(cells, budget: Budget, seed: int = 3) -> CalibrationSetup:
    return CalibrationSetup(
        space=two_parameter_space(),
        fixed={},
        readings=("rad-rad/s",),
        cells=tuple(cells),
        budget=budget,
        seed=seed,
        scenarios=short_scenarios(),
        plausibility_weight=0.0,  # the synthetic twin stays far from relief and vapour
    )


# --- space and cells -----------------------------------------------------------------------


def test_every_bound_has_a_reason_and_lies_inside_the_rigs_own_range():
    meta = {f.name: f.metadata for f in dataclasses.fields(PlantParams)}
    for p in CATALOGUE.values():
        m = meta[p.name]
        assert len(p.reason) > 20, p.key
        assert m["lo"] <= p.lo < p.hi <= m["hi"], p.key
        assert p.lo <= p.start <= p.hi, p.key
    assert set(DEFAULT_FIT) <= set(CATALOGUE)


def test_unit_cube_round_trip_is_exact_to_rounding():
    space = ParameterSpace.default()
    z = np.linspace(0.05, 0.95, len(space))
    values = space.decode(z)
    np.testing.assert_allclose(space.encode(values), z, atol=1e-12)
    # the ends of the cube are the bounds
    lo = space.decode(np.zeros(len(space)))
    assert all(lo[p.key] == pytest.approx(p.lo, rel=1e-12) for p in space.params)


def test_cells_have_the_issue_roles_and_no_esmobc_or_table3_number_is_fitted():
    cells = paper_cells()
    assert len(cells) == 36
    roles = [c.role for c in cells]
    assert roles.count("fit") == 18 and roles.count("holdout") == 9
    assert roles.count("prediction") == 9
    for c in fit_cells():
        assert c.table in (2, 4) and c.controller in ("pid", "pidvff", "stw")
    assert all(c.role == "prediction" for c in cells if c.controller == "esmobc")
    assert all(c.role != "fit" for c in cells if c.table == 3)


# --- objective -------------------------------------------------------------------------------


def test_log_ratio_caps_diverged_and_far_off_cells_at_the_penalty():
    cap = math.log(PENALTY_RATIO)
    assert log_ratio(math.nan, 1.0) == cap
    assert log_ratio(0.0, 1.0) == cap
    assert log_ratio(1e9, 1.0) == cap
    assert log_ratio(2.0, 1.0) == pytest.approx(math.log(2.0))
    cells = [Cell(2, "slow-light", "pid", "Me", 1.0, "fit")]
    assert score({}, cells) == pytest.approx(cap**2)


def test_objective_is_zero_on_targets_generated_by_the_twin_itself():
    cells = synthetic_cells(TRUE, controllers=("pid", "pidvff", "stw"))
    base = ek.load_rig(CalibrationSetup.base_rig)  # as synthetic_cells
    obj = Objective(two_parameter_space(), base, "rad-rad/s", cells, scenarios=short_scenarios())
    # The runs are deterministic (no sensor noise), so the same parameters give J = 0 exactly,
    # and the plausibility penalty is zero too (pressures far below relief, above vapour).
    (res,) = obj.simulate([TRUE])
    assert score(res.sims, cells) == 0.0
    assert obj.penalty(res) == 0.0
    assert len(res.peaks) == 6
    # Through the unit cube, exp(log(.)) moves Dp and Ct by an ulp; the closed loop spreads
    # that, but J stays far below anything a fit resolves (the recovery test stops at 1e-3).
    assert obj(obj.space.encode(TRUE)) < 1e-12
    # ... and a 20 % different displacement does not.
    assert obj(obj.space.encode({**TRUE, "plant.Dp": 1.2 * TRUE["plant.Dp"]})) > 1e-3


def test_plausibility_penalty_is_zero_inside_the_margins_and_one_per_term_at_the_limits():
    plant = PlantParams()
    relief = plant.p_tank + plant.relief_setting
    ok = plant.p_vapour + 2e4
    assert plausibility_penalty(0.89 * relief, ok, 0.5, plant) == 0.0
    assert plausibility_penalty(relief, ok, 0.0, plant) == pytest.approx(1.0)
    assert plausibility_penalty(0.5 * relief, plant.p_vapour, 0.0, plant) == pytest.approx(1.0)
    assert plausibility_penalty(0.5 * relief, ok, 1.0, plant) == pytest.approx(1.0)


# --- search, reproducibility, checkpoint/resume -----------------------------------------------

SMALL = Budget("test", popsize=6, screen_generations=36, generations=0, sigma0=0.2)


@pytest.fixture(scope="module")
def recovered(tmp_path_factory):
    out = tmp_path_factory.mktemp("recover")
    setup = setup_for(synthetic_cells(TRUE), SMALL)
    state = run_search(out, setup, workers=2)
    return out, setup, state


def test_search_recovers_displacement_and_leakage_from_a_perturbed_start(recovered):
    _, _, state = recovered
    best = state.stages["rad-rad/s"].best
    # Start: Dp 2x low, Ct 2.7x high. Tolerances: Dp sets every index about 1:1, so it comes
    # back to 5 %; leakage moves the PID indexes 3-7 % per 10 %, so 25 % is what 6 cells at
    # 216 candidates resolve (observed: well inside both).
    assert best["values"]["plant.Dp"] == pytest.approx(TRUE["plant.Dp"], rel=0.05)
    assert best["values"]["plant.Ct"] == pytest.approx(TRUE["plant.Ct"], rel=0.25)
    assert best["f"] < 1e-3


def test_resume_after_a_stop_gives_the_same_search_as_one_run(recovered, tmp_path):
    _, setup, reference = recovered
    setup = dataclasses.replace(setup, budget=dataclasses.replace(SMALL, screen_generations=4))
    full = run_search(tmp_path / "full", setup, workers=2)

    class Stop(Exception):
        pass

    def stop_after_two(info):
        if info["generation"] == 1:
            raise Stop

    out = tmp_path / "stopped"
    with pytest.raises(Stop):
        run_search(out, setup, workers=2, progress=stop_after_two)
    saved = pickle.loads((out / CHECKPOINT).read_bytes())
    assert saved.stages["rad-rad/s"].generation == 2
    # The stop left a checkpoint: starting again without --resume or --force is refused.
    with pytest.raises(ResumeError):
        run_search(out, setup, workers=2)
    resumed = run_search(out, setup, workers=2, resume=True)
    a, b = full.stages["rad-rad/s"], resumed.stages["rad-rad/s"]
    assert [h["best_f"] for h in a.history] == [h["best_f"] for h in b.history]
    assert a.best == b.best
    # The first generations agree with the longer reference search too (same seed).
    first = [h["best_f"] for h in reference.stages["rad-rad/s"].history[:4]]
    assert first == [h["best_f"] for h in a.history]


def test_generation_logged_but_not_checkpointed_is_replayed_not_resimulated(recovered, tmp_path):
    _, setup, _ = recovered
    setup = dataclasses.replace(setup, budget=dataclasses.replace(SMALL, screen_generations=3))
    out = tmp_path / "replay"
    copies = {}

    def keep(info):
        copies[info["generation"]] = (out / CHECKPOINT).read_bytes()

    full = run_search(out, setup, workers=2, progress=keep)
    # Pretend the run was killed after generation 2 was evaluated and logged, before its
    # checkpoint: put back the checkpoint written after generation 1.
    (out / CHECKPOINT).write_bytes(copies[1])
    resumed = run_search(out, setup, workers=2, resume=True)
    last = resumed.stages["rad-rad/s"].history[-1]
    assert last["replayed"] == SMALL.popsize
    assert resumed.stages["rad-rad/s"].best == full.stages["rad-rad/s"].best
    lines = (out / EVALUATIONS).read_text().splitlines()
    assert len(lines) == 3 * SMALL.popsize  # nothing was evaluated twice


def test_resume_with_other_settings_is_refused(recovered, tmp_path):
    _, setup, _ = recovered
    tiny = dataclasses.replace(setup, budget=dataclasses.replace(SMALL, screen_generations=1))
    run_search(tmp_path, tiny, workers=2)
    with pytest.raises(ResumeError, match="different settings"):
        run_search(tmp_path, dataclasses.replace(tiny, seed=99), workers=2, resume=True)


# --- outputs -----------------------------------------------------------------------------------


def test_outputs_have_one_entry_per_cell_and_the_preset_loads_back(recovered, tmp_path):
    out, setup, state = recovered
    work = tmp_path / "outputs"
    shutil.copytree(out, work)
    outcome = evaluate_outcome(setup, state, workers=2)
    doc = write_outputs(work, setup, state, outcome, "pytest")
    data = json.loads((work / "calibration.json").read_text())
    assert len(data["cells"]) == 36
    keys = {"table", "scenario", "controller", "index", "paper", "sim", "role"}
    assert all(keys <= set(c) for c in data["cells"])
    assert [p["key"] for p in data["parameters"]] == ["plant.Dp", "plant.Ct"]
    assert all(p["lo"] <= p["value"] <= p["hi"] for p in data["parameters"])
    assert "## Sensitivity" in (work / "report.md").read_text()
    rig = ek.load_rig(work / "paper-rig.toml")
    assert rig.plant.Dp == doc["parameters"][0]["value"]
    assert preset_toml(doc, outcome.rig) == (work / "paper-rig.toml").read_text()


def test_shipped_paper_rig_reproduces_its_recorded_fast_light_pid_cells():
    from ehakit.params.presets import _preset_dir
    from ehakit.params.spec import read_toml

    data = read_toml(_preset_dir() / "paper-rig.toml")
    prov = data["provenance"]
    assert prov["objective"] >= 0 and prov["gain_units"] in ek.control.GAIN_UNITS
    rig = ek.load_rig("paper-rig")
    result = ek.simulate(
        ek.make_controller("pid", gain_units=prov["gain_units"]), "fast-light", rig
    )
    m = result.metrics()
    recorded = {
        c["index"]: c["sim"]
        for c in prov["cells"]
        if c["scenario"] == "fast-light" and c["controller"] == "pid"
    }
    # The preset is the fitted twin: its own runs repeat the recorded numbers (deterministic).
    for index, column in (("Me", "Me_deg"), ("mu", "mu_deg"), ("sigma", "sigma_deg")):
        assert m[column] == pytest.approx(recorded[index], rel=1e-9)


def test_a_parameter_the_fit_cannot_see_is_reported_and_reset_to_its_start():
    from ehakit.calibration.report import unidentified

    space = ParameterSpace(["plant.Dp", "plant.pump_speed_max"])
    cells = synthetic_cells(TRUE)
    setup = dataclasses.replace(setup_for(cells, SMALL), space=space)
    # PID on this twin commands well under 300 rad/s: a 300 or 419 rad/s limit never binds,
    # so the fitted indexes are identical bit for bit; a 20 % different Dp changes them.
    values = {"plant.Dp": 1.2 * TRUE["plant.Dp"], "plant.pump_speed_max": 300.0}
    assert unidentified(setup, "rad-rad/s", values, workers=2) == ["plant.pump_speed_max"]


def test_plausibility_flags_the_shipped_twins_limit_cycle_and_not_smooth_tracking():
    pid = {"pid": ek.make_controller("pid")}
    slow = {"slow-light": ek.load_scenario("slow-light")}
    fast = {"fast-light": ek.load_scenario("fast-light")}
    (twin,) = plausibility(ek.load_rig("paper-rig"), pid, slow, workers=1)
    assert twin["limit_cycle"] and twin["load_pressure_peaks_per_period"] > 20
    assert twin["load_pressure_swing_pa"] > 1e6
    (smooth,) = plausibility(ek.load_rig("air-friction-rig"), pid, fast, workers=1)
    assert not smooth["limit_cycle"]
    assert smooth["load_pressure_peaks_per_period"] == pytest.approx(1.0)


def test_twin_waveforms_example_writes_its_figure_and_never_overwrites(tmp_path, capsys):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "twin_waveforms.py"
    spec = importlib.util.spec_from_file_location("twin_waveforms", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    out = tmp_path / "waves.png"
    example.main("paper-rig", str(out))
    assert out.stat().st_size > 0
    lines = capsys.readouterr().out.splitlines()
    assert len([ln for ln in lines if ln.startswith(("slow-light", "fast-light"))]) == 6
    before = out.read_bytes()
    with pytest.raises(SystemExit, match="exists"):
        example.main("paper-rig", str(out))
    assert out.read_bytes() == before
