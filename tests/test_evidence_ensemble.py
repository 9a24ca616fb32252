"""The stored-ensemble format: what is saved loads back, and bad files are refused by name."""

from __future__ import annotations

import pytest

from ehakit.control import make_controller
from ehakit.evidence import Ensemble, Member, apply_readings, load_ensemble, save_ensemble
from ehakit.params import ParameterError


def _two_members() -> Ensemble:
    return Ensemble(
        members=(
            Member(
                "m000",
                {"plant.Ct": 1e-13, "sensor.delay_samples": 2.0},
                {"pid": "deg-rpm"},
                1.0,
                -3.0,
            ),
            Member(
                "m001", {"plant.Ct": 2e-13, "sensor.delay_samples": 0.0}, {"pid": "rad-rad/s"}, 3.0
            ),
        ),
        base="table1",
        evidence="test",
        provenance={"sampler": "none"},
    )


def test_an_ensemble_round_trips_through_parquet(tmp_path):
    path = save_ensemble(_two_members(), tmp_path / "e.parquet")
    back = load_ensemble(path)
    assert [m.name for m in back.members] == ["m000", "m001"]
    assert back.weights.tolist() == [0.25, 0.75]
    rigs = back.rigs()
    assert rigs[0].plant.Ct == 1e-13 and rigs[1].plant.Ct == 2e-13
    # an integer field comes back as an int, whatever Parquet stored
    assert rigs[0].sensor.delay_samples == 2 and isinstance(rigs[0].sensor.delay_samples, int)
    assert back.provenance == {"sampler": "none"} and back.evidence == "test"


def test_readings_set_the_gain_units_of_the_controllers_they_name():
    m = _two_members().members[0]
    assert apply_readings(make_controller("pid"), m.readings).gain_units == "deg-rpm"
    assert apply_readings(make_controller("stw"), m.readings).gain_units == "rad-rad/s"
    esmobc = make_controller("esmobc")
    assert apply_readings(esmobc, m.readings) is esmobc


def test_bad_ensembles_are_refused_naming_the_problem(tmp_path):
    not_parquet = tmp_path / "x.parquet"
    not_parquet.write_text("hello")
    with pytest.raises(ParameterError, match="not a readable Parquet"):
        load_ensemble(not_parquet)
    with pytest.raises(ParameterError, match="unknown ensemble"):
        load_ensemble("no-such-ensemble")
    with pytest.raises(ParameterError, match="unique"):
        Ensemble(members=(Member("a", {}), Member("a", {})))
    with pytest.raises(ParameterError, match="weight"):
        Ensemble(members=(Member("a", {}, weight=float("nan")),))
