"""Property-based tests (hypothesis): parsers never crash, indexes keep their relations.

Every parser of user input either returns a value or raises the one documented error
(:class:`~ehakit.params.ParameterError` / ``CliError``, exit status 2), whatever the input:
random text for ``--set``, random bytes and random tables for rig files and study specs.
"""

from __future__ import annotations

import contextlib
import math
import tomllib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from ehakit.cli_common import CliError
from ehakit.metrics import all_indexes
from ehakit.overrides import parse_settings
from ehakit.params import ParameterError
from ehakit.params.presets import load_rig
from ehakit.study.spec import load_study, parse_study

SETTINGS = settings(
    max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
KEYS = [
    "plant.Af",
    "plant.beta",
    "sensor.noise_std",
    "timing.substeps",
    "controller.k1",
    "controller.observer.eta",
    "scenario.duration",
    "scenario.reference.offset_deg",
]


@SETTINGS
@given(st.lists(st.text(max_size=30), max_size=4))
def test_set_parser_returns_settings_or_one_error(items):
    try:
        out = parse_settings(items)
    except CliError as exc:
        assert str(exc)
        return
    assert len(out.rig) + len(out.controller) + len(out.scenario) <= len(items)


@SETTINGS
@given(st.sampled_from(KEYS), st.floats(allow_nan=False, allow_infinity=False, width=64))
def test_set_parser_keeps_numbers(key, value):
    out = parse_settings([f"{key}={value!r}"])
    got = {
        **out.rig,
        **{f"controller.{k}": v for k, v in out.controller.items()},
        **{f"scenario.{k}": v for k, v in out.scenario.items()},
    }
    assert got[key] == value


@SETTINGS
@given(st.binary(max_size=300))
def test_rig_file_of_random_bytes_is_a_rig_or_a_parameter_error(tmp_path, data):
    path = tmp_path / "rig.toml"
    path.write_bytes(data)
    try:
        load_rig(path)
    except ParameterError as exc:
        assert "rig.toml" in str(exc)  # every file error names the file


PLANT_KEYS = ["Af", "Ba", "beta", "Ct", "V01", "pump_speed_max", "air_fraction", "nosuch"]
VALUES = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**12), 10**12),
    st.text(max_size=5),
    st.booleans(),
)


@SETTINGS
@given(
    st.dictionaries(st.sampled_from(PLANT_KEYS), VALUES, max_size=4),
    st.sampled_from(["default-rig", "table1", "nosuch", None]),
)
def test_rig_tables_give_a_valid_rig_or_a_named_error(tmp_path, plant, base):
    lines = [] if base is None else [f'base = "{base}"']
    lines.append("[plant]")
    for k, v in plant.items():
        if isinstance(v, str):
            v = '"' + v.replace("\\", "").replace('"', "") + '"'
        elif isinstance(v, bool):
            v = str(v).lower()
        elif isinstance(v, float) and not math.isfinite(v):
            v = "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
        lines.append(f"{k} = {v}")
    path = tmp_path / "r.toml"
    path.write_text("\n".join(lines) + "\n")
    try:
        rig = load_rig(path)
    except ParameterError as exc:
        assert "r.toml" in str(exc)
        return
    for k, v in plant.items():  # accepted values arrive unchanged and in range
        assert getattr(rig.plant, k) == v


@SETTINGS
@given(st.binary(max_size=400))
def test_study_spec_of_random_bytes_is_refused_cleanly(tmp_path, data):
    path = tmp_path / "spec.toml"
    path.write_bytes(data)
    with pytest.raises(ParameterError):
        load_study(path)


TABLE = st.recursive(
    st.one_of(
        st.integers(-5, 10**6), st.floats(allow_nan=False), st.text(max_size=8), st.booleans()
    ),
    lambda inner: st.one_of(
        st.lists(inner, max_size=3), st.dictionaries(st.text(max_size=8), inner, max_size=3)
    ),
    max_leaves=12,
)


@SETTINGS
@given(
    st.dictionaries(
        st.sampled_from(["montecarlo", "sweep", "parameters", "other"]),
        st.dictionaries(
            st.sampled_from(
                ["runs", "controllers", "scenarios", "seed", "plant.Af", "axes", "name"]
            ),
            TABLE,
            max_size=4,
        ),
        max_size=3,
    )
)
def test_study_spec_tables_validate_or_raise_a_parameter_error(data):
    with contextlib.suppress(ParameterError):
        parse_study(data)


ERRORS = st.lists(st.floats(-math.pi, math.pi), min_size=1, max_size=200)


@SETTINGS
@given(ERRORS, st.floats(0.1, 100.0))
def test_indexes_keep_their_relations(e, limit):
    e1 = np.array(e)
    u = np.clip(np.cumsum(e1), -limit, limit)
    m = {k: float(v) for k, v in all_indexes(e1, u, u, limit).items()}
    tol = 1e-9 * max(1.0, m["Me_deg"])
    assert 0 <= m["mu_deg"] <= m["rmse_deg"] + tol <= m["Me_deg"] + 2 * tol
    # sigma is the spread of |e| about its mean: sigma² = rmse² - mu²
    assert m["sigma_deg"] ** 2 == pytest.approx(
        m["rmse_deg"] ** 2 - m["mu_deg"] ** 2, abs=1e-9 * max(1.0, m["rmse_deg"] ** 2)
    )
    assert 0 <= m["sat_frac"] <= 1 and 0 <= m["u_max"] <= limit + 1e-12 and m["u_tv"] >= 0
    # Me and mu scale with the error; the indexes of -e equal those of e
    twice = all_indexes(2 * e1, u, u, limit)
    assert float(twice["Me_deg"]) == pytest.approx(2 * m["Me_deg"])
    assert float(all_indexes(-e1, u, u, limit)["mu_deg"]) == pytest.approx(m["mu_deg"])


def test_toml_floats_survive_the_parser():
    assert tomllib.loads("a = 1e10")["a"] == 1e10
