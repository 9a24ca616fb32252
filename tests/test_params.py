"""Parameter sets: validation names the field and its range; presets and scenarios load."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import pytest

import ehakit as ek
from ehakit.observers.esmo import ESMO
from ehakit.params import PRESETS, ModelParams, PlantParams, Rig, SensorParams, TimingParams
from ehakit.params.presets import DEFAULT_RIG

# (section, field, bad value, range text the message must show)
OUT_OF_RANGE = [
    ("plant", "V01", -1e-5, "(0, 1] m³"),
    ("plant", "V02", 0.0, "(0, 1] m³"),
    ("plant", "Ct", 1.0, "[0, 1e-09] m³/(s·Pa)"),
    ("plant", "air_fraction", 0.5, "[0, 0.2] -"),
    ("plant", "beta", float("nan"), "[1e+06, 1e+10] Pa"),
    ("plant", "pump_speed_max", float("inf"), "(0, 100000] rad/s"),
    ("timing", "sample_time", 0.0, "(0, 1] s"),
    ("timing", "sample_time", -1e-3, "(0, 1] s"),
    ("timing", "substeps", 0, "[1, 10000] -"),
    ("sensor", "counts_per_rev", -1, "[0, 1e+09] 1/rev"),
    ("sensor", "noise_std", 2.0, "[0, 1] rad"),
]
SECTION_CLASSES = {"plant": PlantParams, "sensor": SensorParams, "timing": TimingParams}


def _message(exc_info) -> str:
    return str(exc_info.value)


@pytest.mark.parametrize(("section", "field", "value", "allowed"), OUT_OF_RANGE)
def test_out_of_range_value_names_the_field_and_range_when_constructed(
    section, field, value, allowed
):
    with pytest.raises(ek.ParameterError) as info:
        SECTION_CLASSES[section](**{field: value})
    assert f"{section}.{field}" in _message(info)
    assert allowed in _message(info)


@pytest.mark.parametrize(("section", "field", "value", "allowed"), OUT_OF_RANGE)
def test_out_of_range_value_names_the_field_and_range_in_a_toml_file(
    section, field, value, allowed, tmp_path
):
    text = repr(value)  # TOML spells nan and inf the way Python prints them
    path = tmp_path / "bad.toml"
    path.write_text(f"[{section}]\n{field} = {text}\n")
    with pytest.raises(ek.ParameterError) as info:
        ek.load_rig(path)
    message = _message(info)
    assert f"{section}.{field}" in message
    assert allowed in message
    assert str(path) in message  # and which file


@pytest.mark.parametrize(("section", "field", "value", "allowed"), OUT_OF_RANGE)
def test_out_of_range_override_names_the_field_and_range(section, field, value, allowed):
    with pytest.raises(ek.ParameterError) as info:
        ek.load_rig("air-friction-rig").with_overrides({f"{section}.{field}": value})
    assert f"{section}.{field}" in _message(info)
    assert allowed in _message(info)


@pytest.mark.parametrize(
    ("toml", "fragments"),
    [
        ('[plant]\nJa = "heavy"\n', ["plant.Ja", "must be a number", "(0, 1000] kg·m²"]),
        ("[plant]\nDa = true\n", ["plant.Da", "must be a number", "(0, 0.01] m³/rad"]),
        ("[timing]\nsubsteps = 2.5\n", ["timing.substeps", "whole number"]),
        ("[plant]\nfoo = 1.0\n", ["unknown parameter plant.foo", "known:", "Ja"]),
        ("[plant]\nv01 = 1e-5\n", ["unknown parameter plant.v01"]),  # names are exact
        ("[pump]\nDp = 1e-8\n", ["unknown section [pump]", "plant, sensor, timing"]),
        ("plant = 3\n", ["[plant] must be a table"]),
        ("[plant\nJa = 1\n", ["invalid TOML"]),
    ],
)
def test_bad_toml_content_is_reported_by_name(toml, fragments, tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text(toml)
    with pytest.raises(ek.ParameterError) as info:
        ek.load_rig(path)
    for fragment in fragments:
        assert fragment in _message(info)


def test_a_missing_rig_file_or_preset_is_reported(tmp_path):
    with pytest.raises(ek.ParameterError, match="no such file"):
        ek.load_rig(tmp_path / "absent.toml")
    with pytest.raises(ek.ParameterError, match=re.escape("table1")):
        ek.load_rig("no-such-preset")


@pytest.mark.parametrize(("crack", "open_"), [(10.0, 5.0), (10.0, 10.0)])
def test_pocv_must_open_above_its_cracking_speed(crack, open_):
    with pytest.raises(ek.ParameterError) as info:
        PlantParams(pocv_speed_crack=crack, pocv_speed_open=open_)
    assert "plant.pocv_speed_open" in _message(info)
    assert "plant.pocv_speed_crack" in _message(info)


def test_vapour_pressure_must_be_below_the_tank_pressure():
    with pytest.raises(ek.ParameterError, match=re.escape("plant.p_vapour")):
        PlantParams(p_vapour=2e5, p_tank=1e5)


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: ModelParams(V01=-1.0), "model.V01"),
        (lambda: ESMO(eps=0.0), "observer.eps"),
        (lambda: ek.make_controller("esmobc", k1=-80.0), "controller.k1"),
        (lambda: ek.make_controller("pid", **{"model.Ct": -1.0}), "model.Ct"),
        (lambda: ek.make_controller("pid", **{"observer.substeps": 0}), "observer.substeps"),
    ],
)
def test_controller_model_and_observer_settings_are_validated_too(make, field):
    with pytest.raises(ek.ParameterError, match=re.escape(field)):
        make()


# --- presets --------------------------------------------------------------------------------

TABLE_1 = {  # the paper's Table 1 (equations.md §1), SI units
    "Ja": 0.25,
    "Da": 5.8442e-6,
    "Ba": 10.0,
    "Af": 10.0,
    "Ct": 4.267e-12,
    "beta": 1.5e9,
    "Dp": 0.1544e-7,
    "V01": 1.25e-5,
    "V02": 2.27e-5,
    "tau1": 100.0,
    "tau2": 5.0,
}


def test_presets_include_table1_and_the_default_rig():
    assert {"table1", "air-friction-rig"} <= set(PRESETS)


@pytest.mark.parametrize("name", PRESETS)
def test_every_preset_loads_under_its_name(name):
    rig = ek.load_rig(name)
    assert isinstance(rig, Rig)
    assert rig.name == name
    assert rig.description  # every preset says what it is


def test_controllers_nominal_model_is_table_1():
    model = ModelParams()
    for key, value in TABLE_1.items():
        assert getattr(model, key) == value, key


def test_table1_preset_runs_table_1_literally_as_the_truth():
    plant = ek.load_rig("table1").plant
    for key, value in TABLE_1.items():
        assert getattr(plant, key) == value, key


def test_default_rig_differs_from_the_controllers_model():
    # The issue asks for an explicit, documented mismatch between truth and model.
    plant, model = ek.load_rig("air-friction-rig").plant, ModelParams()
    differing = [k for k in TABLE_1 if getattr(plant, k) != getattr(model, k)]
    assert differing or plant.air_fraction > 0


@pytest.mark.parametrize("name", PRESETS)
def test_rig_to_dict_round_trips_through_from_dict_and_json(name):
    rig = ek.load_rig(name)
    assert Rig.from_dict(rig.to_dict()) == rig
    assert Rig.from_dict(json.loads(json.dumps(rig.to_dict()))) == rig  # as in results.json
    changed = rig.with_overrides(
        {"plant.Af": 12.5, "timing.substeps": 20, "sensor.noise_std": 1e-4}
    )
    assert Rig.from_dict(changed.to_dict()) == changed
    assert changed != rig


def test_a_rig_toml_file_loads_with_its_values(tmp_path):
    path = tmp_path / "my-bench.toml"
    path.write_text("[plant]\nAf = 11.0\nmass = 2.0\n[timing]\nsubsteps = 20\n")
    rig = ek.load_rig(path)
    assert rig.name == "my-bench"
    assert rig.plant.Af == 11.0 and rig.plant.mass == 2.0 and rig.timing.substeps == 20
    assert rig.plant.Ba == ek.load_rig("default-rig").plant.Ba  # the rest: the default rig
    (tmp_path / "t1.toml").write_text('base = "table1"\n[plant]\nAf = 11.0\n')
    assert ek.load_rig(tmp_path / "t1.toml").plant.Ba == PlantParams().Ba  # Table 1


# --- scenarios ------------------------------------------------------------------------------

PAPER_SCENARIOS = {
    # name: (amplitude deg, frequency Hz, offset deg, load kg, evaluation window s)
    "slow-light": (30.0, 0.05, 35.0, 1.0, 20.0),
    "slow-heavy": (30.0, 0.05, 35.0, 21.0, 20.0),
    "fast-light": (20.0, 0.5, 25.0, 1.0, 2.0),
}


def test_shipped_scenarios_are_the_papers_three_in_table_order():
    assert ek.scenario_names() == ["slow-light", "slow-heavy", "fast-light"]


@pytest.mark.parametrize("name", sorted(PAPER_SCENARIOS))
def test_shipped_scenario_matches_section_4_2(name):
    amp, freq, offset, load, window = PAPER_SCENARIOS[name]
    s = ek.load_scenario(name)
    assert (s.reference.amplitude_deg, s.reference.frequency_hz) == (amp, freq)
    assert s.reference.offset_deg == offset and s.load_mass == load
    # Starts at 5 deg at rest; the window is the last full reference period.
    angle, rate, _ = s.reference(0.0)
    assert math.degrees(angle) == pytest.approx(5.0, abs=1e-12)  # rounding of sin(-pi/2)
    assert rate == pytest.approx(0.0, abs=1e-15)
    assert s.eval_window == window == pytest.approx(s.reference.period)
    assert s.duration >= 2 * s.eval_window  # a full period to settle before the window


def test_scenario_validation_names_the_field(tmp_path):
    with pytest.raises(ek.ParameterError, match="eval_window"):
        ek.load_scenario("slow-light").with_overrides({"eval_window": 50.0})
    with pytest.raises(ek.ParameterError, match=re.escape("scenario.durration")):
        ek.load_scenario("slow-light").with_overrides({"durration": 5.0})
    path = tmp_path / "s.toml"
    path.write_text("duration = 5.0\neval_window = 1.0\n[reference]\nfrequency = 2.0\n")
    with pytest.raises(ek.ParameterError, match=re.escape("reference.frequency")):
        ek.load_scenario(path)
    with pytest.raises(ek.ParameterError, match="slow-light"):
        ek.load_scenario("no-such-scenario")


def test_default_rig_alias_is_the_current_default_and_the_old_rig_kept():
    assert ek.load_rig("default-rig") == ek.load_rig(DEFAULT_RIG)
    assert ek.load_rig("default-rig").name == DEFAULT_RIG
    assert ek.load_rig("air-friction-rig").plant.air_fraction == 0.002
    # The default rig is the joint posterior's best sample (issue 19): it departs from
    # Table 1 (the table1 preset) only in the prior's parameters, and records the gain
    # readings and the evidence that produced it.
    from ehakit.evidence.prior import PRIOR
    from ehakit.params.presets import load_readings, read_toml

    default, table1 = ek.load_rig(DEFAULT_RIG), ek.load_rig("table1")
    changed = set()
    for section in ("plant", "sensor", "timing"):
        mine, theirs = default.to_dict()[section], table1.to_dict()[section]
        changed |= {f"{section}.{k}" for k, v in mine.items() if theirs[k] != v}
    assert changed and changed <= {p.key for p in PRIOR}
    assert set(load_readings(DEFAULT_RIG)) == {"pid", "pidvff", "stw"}
    assert load_readings("default-rig") == load_readings(DEFAULT_RIG)
    preset = Path(ek.__file__).parent / "presets" / f"{DEFAULT_RIG}.toml"
    assert read_toml(preset)["provenance"]["evidence"] == "both"
    assert load_readings("table1") == {}
