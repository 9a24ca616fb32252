"""Study specs: what loads, and every rejection names the file, line, table and key."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from ehakit.params import ParameterError
from ehakit.study import load_study
from ehakit.study.distributions import Choice, LogNormal, Normal, Uniform, parse_distribution

EXAMPLES = Path(__file__).resolve().parents[1] / "examples" / "studies"

HEAD = """\
[montecarlo]
name = "t"
controllers = ["esmobc"]
scenarios = ["fast-light"]
runs = 4
seed = 1

[parameters]
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return path


def rejects(tmp_path: Path, text: str, *fragments: str, line: int | None = None) -> str:
    with pytest.raises(ParameterError) as info:
        load_study(write(tmp_path, text))
    message = str(info.value)
    for fragment in fragments:
        assert fragment in message, message
    if line is not None:
        assert re.search(rf"spec\.toml:{line}:", message), message
    return message


@pytest.mark.parametrize("name", sorted(p.stem for p in EXAMPLES.glob("*.toml")))
def test_shipped_example_specs_load(name):
    study = load_study(EXAMPLES / f"{name}.toml")
    assert study.n_runs == study.n_points * len(study.controllers) * len(study.scenarios)


def test_issue_target_spec_has_the_five_plant_parameters_and_the_load():
    study = load_study(EXAMPLES / "fast-light-robustness.toml")
    assert study.n_runs == 10_000
    keys = {p.key.text for p in study.parameters}
    assert keys == {f"plant.{k}" for k in ("beta", "Ct", "Ba", "Af", "Ja")} | {"scenario.load_mass"}


def test_dotted_and_quoted_parameter_keys_are_the_same_parameter(tmp_path):
    a = load_study(write(tmp_path, HEAD + '"plant.beta" = { dist = "uniform", percent = 5 }\n'))
    b = load_study(write(tmp_path, HEAD + 'plant.beta = { dist = "uniform", percent = 5 }\n'))
    c = load_study(write(tmp_path, HEAD.replace("[parameters]\n", "[parameters.plant]\n")
                         + 'beta = { dist = "uniform", percent = 5 }\n'))  # fmt: skip
    assert a.fingerprint() == b.fingerprint() == c.fingerprint()


def test_unknown_parameter_name_is_an_error_naming_its_line(tmp_path):
    text = HEAD + '"plant.betta" = { dist = "uniform", percent = 20 }\n'
    rejects(tmp_path, text, "[parameters] plant.betta", "unknown parameter", line=9)


def test_unknown_namespace_is_an_error(tmp_path):
    rejects(tmp_path, HEAD + "rig.beta = 1.0\n", "unknown parameter namespace 'rig'", line=9)


def test_impossible_uniform_low_above_high_names_the_key(tmp_path):
    text = HEAD + '"plant.Af" = { dist = "uniform", low = 5, high = 2 }\n'
    rejects(tmp_path, text, "[parameters] plant.Af", "must be below high", line=9)


def test_distribution_reaching_outside_the_field_range_is_rejected(tmp_path):
    # pump_leak_share lives in [0, 1]; 0.5 x (1 ± 1.5) reaches -0.25 and 1.25.
    text = HEAD + '"plant.pump_leak_share" = { dist = "uniform", percent = 150 }\n'
    rejects(tmp_path, text, "reaches", "out of range", line=9)


def test_untruncated_normal_on_a_positive_parameter_is_rejected(tmp_path):
    # mean: the default rig's Af, std 6: the default 4-sigma truncation reaches Af - 24 N·m
    # (-14 on table1-low-leak, -16.4 on paper-evidence, Af = 7.58): below 0.
    import ehakit as ek

    low = ek.load_rig().plant.Af - 4 * 6.0
    assert low < 0
    text = HEAD + '"plant.Af" = { dist = "normal", std = 6.0 }\n'
    rejects(tmp_path, text, f"reaches {low:g}", "out of range")
    ok = HEAD + '"plant.Af" = { dist = "normal", std = 6.0, low = 0.0 }\n'
    load_study(write(tmp_path, ok))


def test_unknown_distribution_and_unknown_distribution_key(tmp_path):
    rejects(tmp_path, HEAD + '"plant.Af" = { dist = "beta" }\n', "unknown dist = 'beta'", line=9)
    rejects(
        tmp_path,
        HEAD + '"plant.Af" = { dist = "uniform", pct = 3 }\n',
        "unknown key 'pct'",
        line=9,
    )


def test_continuous_distribution_on_a_whole_number_field_is_rejected(tmp_path):
    text = HEAD + '"sensor.counts_per_rev" = { dist = "uniform", low = 1000, high = 5000 }\n'
    rejects(tmp_path, text, "whole-number parameter", line=9)
    text = HEAD + '"sensor.counts_per_rev" = { dist = "choice", values = [4096, 1000.5] }\n'
    rejects(tmp_path, text, "must be a whole number")


def test_plant_mass_is_redirected_to_the_scenario_load(tmp_path):
    rejects(tmp_path, HEAD + '"plant.mass" = 3.0\n', "use scenario.load_mass")


def test_controller_key_missing_on_one_controller_suggests_the_specific_form(tmp_path):
    text = HEAD.replace('["esmobc"]', '["esmobc", "pid"]') + '"controller.k1" = 90.0\n'
    rejects(tmp_path, text, "controller pid", "controller.NAME.FIELD")
    ok = HEAD.replace('["esmobc"]', '["esmobc", "pid"]') + '"controller.esmobc.k1" = 90.0\n'
    load_study(write(tmp_path, ok))


def test_controller_specific_key_for_a_controller_not_in_the_study(tmp_path):
    rejects(tmp_path, HEAD + '"controller.pid.Kp" = 10.0\n', "does not run")


def test_unknown_key_in_the_study_table_names_its_line(tmp_path):
    text = HEAD.replace("seed = 1\n", "seed = 1\nchunks = 3\n")
    rejects(tmp_path, text, "[montecarlo] chunks", "unknown key", line=7)


@pytest.mark.parametrize(
    ("change", "fragments"),
    [
        (("runs = 4\n", ""), ("[montecarlo] runs", "is required")),
        (("runs = 4\n", "runs = 0\n"), ("runs", "out of range")),
        (("runs = 4\n", "runs = 2.5\n"), ("runs", "whole number")),
        (("seed = 1\n", 'seed = 1\nsampling = "sobol"\n'), ("sampling", "'sobol'")),
        (("seed = 1\n", 'seed = 1\nworst_by = "Me"\n'), ("worst_by", "allowed")),
        (('["fast-light"]', '["fast-heavy"]'), ("scenarios", "unknown scenario")),
        (('["esmobc"]', '["lqr"]'), ("controllers", "unknown controller")),
        (('["esmobc"]', '["pid", "pid"]'), ("controllers", "listed twice")),
    ],
)
def test_invalid_study_table_values(tmp_path, change, fragments):
    rejects(tmp_path, HEAD.replace(*change), *fragments)


def test_sweep_spec_run_as_montecarlo_is_an_error(tmp_path):
    path = EXAMPLES / "omega-vs-sample-time.toml"
    with pytest.raises(ParameterError, match="this is a sweep spec"):
        load_study(path, kind="montecarlo")


SWEEP = """\
[sweep]
controllers = ["esmobc"]
scenarios = ["fast-light"]

[sweep.x]
key = "controller.observer.omega"
values = [60, 120, 240]

[parameters]
"""


def test_sweep_rejects_random_parameters_and_unsorted_axes(tmp_path):
    rejects(
        tmp_path,
        SWEEP + '"plant.Af" = { dist = "uniform", percent = 5 }\n',
        "fixed values only",
        line=10,
    )
    rejects(tmp_path, SWEEP.replace("[60, 120, 240]", "[120, 60]"), "strictly increasing", line=7)
    rejects(tmp_path, SWEEP.replace("[60, 120, 240]", "[0, 60]"), "out of range")


def test_sweep_axis_by_start_stop_num_on_a_log_scale(tmp_path):
    axis = 'start = 10\nstop = 1000\nnum = 3\nscale = "log"'
    text = SWEEP.replace("values = [60, 120, 240]", axis)
    study = load_study(write(tmp_path, text))
    np.testing.assert_allclose(study.axes[0].values, [10, 100, 1000], rtol=1e-12)


def test_sampled_combination_breaking_a_cross_field_rule_names_the_point(tmp_path):
    # Each value alone is in range, but eval_window > duration is not allowed.
    text = HEAD + '"scenario.duration" = 1.0\n"scenario.eval_window" = 2.0\n'
    rejects(tmp_path, text, "point 0", "eval_window")


def test_multiline_description_does_not_confuse_line_numbers(tmp_path):
    text = HEAD.replace(
        'name = "t"\n', 'name = "t"\ndescription = """\nfake = 1\nrig.beta = 2\n"""\n'
    )
    text += '"plant.betta" = 1.0\n'
    rejects(tmp_path, text, "plant.betta", line=13)


# ---------------------------------------------------------------- distributions


def test_uniform_percent_spans_nominal_plus_minus_percent():
    d = parse_distribution({"dist": "uniform", "percent": 20}, "k")
    assert isinstance(d, Uniform)
    v = d.ppf(np.array([0.0, 0.5, 1.0]), 10.0)
    np.testing.assert_allclose(v, [8.0, 10.0, 12.0], rtol=1e-15)


def test_truncated_normal_and_lognormal_stay_in_their_bounds_and_centre():
    u = (np.arange(20000) + 0.5) / 20000  # stratified: quantiles exact to O(1/n)
    n = parse_distribution({"dist": "normal", "percent": 10, "truncate": 2.0}, "k")
    assert isinstance(n, Normal)
    v = n.ppf(u, 100.0)
    assert v.min() >= 80.0 and v.max() <= 120.0
    assert abs(np.median(v) - 100.0) < 1e-3  # symmetric truncation keeps the median
    ln = parse_distribution({"dist": "lognormal", "median": 2e-3, "sigma": 0.5}, "k")
    assert isinstance(ln, LogNormal)
    w = ln.ppf(u, 1.0)
    assert abs(np.median(w) / 2e-3 - 1) < 1e-3
    assert w.min() >= 2e-3 * np.exp(-2.0) - 1e-15 and w.max() <= 2e-3 * np.exp(2.0) + 1e-15


def test_choice_frequencies_follow_the_weights():
    d = parse_distribution({"dist": "choice", "values": [1, 2, 3], "weights": [1, 1, 2]}, "k")
    assert isinstance(d, Choice)
    u = (np.arange(4000) + 0.5) / 4000
    v = d.ppf(u, 0.0)
    counts = [int((v == x).sum()) for x in (1, 2, 3)]
    assert counts == [1000, 1000, 2000]  # stratified draws: exact proportions


@pytest.mark.parametrize(
    ("raw", "fragment"),
    [
        ({"dist": "normal", "mean": 1.0}, "exactly one of std, percent"),
        ({"dist": "normal", "std": -1.0}, "must not be negative"),
        ({"dist": "lognormal", "median": -1.0, "sigma": 0.1}, "must be positive"),
        ({"dist": "lognormal", "median": 1.0}, "needs sigma"),
        ({"dist": "choice", "values": []}, "non-empty list"),
        ({"dist": "choice", "values": [1, 2], "weights": [1]}, "as long as values"),
        ({"dist": "choice", "values": [1, 2], "weights": [0, 0]}, "positive sum"),
        ({"dist": "uniform", "low": 1.0}, "needs both low and high"),
        ({"dist": "uniform", "low": 1.0, "high": 2.0, "percent": 3}, "either low and high"),
        ({"dist": "fixed"}, "needs value"),
        ({"percent": 3}, "missing dist"),
        ("abc", "must be a number"),
    ],
)
def test_impossible_distributions_are_rejected(raw, fragment):
    with pytest.raises(ParameterError, match=re.escape(fragment)):
        parse_distribution(raw, "[parameters] k")


def test_a_value_out_of_range_reads_as_key_equals_value(tmp_path):
    spec = tmp_path / "s.toml"
    spec.write_text('[montecarlo]\nruns = 0\ncontrollers = ["pid"]\nscenarios = ["fast-light"]\n')
    with pytest.raises(ParameterError) as info:
        load_study(spec)
    assert f"{spec}:2: [montecarlo] runs = 0 is out of range; allowed [1, " in str(info.value)
