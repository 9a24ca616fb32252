"""The comparison over an ensemble of rigs: bands, probabilities, readings, warnings.

The statistics are checked on numbers whose answer is known; the runs on small
constructed ensembles (short scenarios), against single runs of the same rigs.
"""

from __future__ import annotations

import numpy as np
import pytest

import ehakit as ek
from ehakit.comparison import bands
from ehakit.comparison.document import ensemble_section, ranking, warning_lines
from ehakit.comparison.members import (
    ENVELOPE_POINTS,
    envelope_picks,
    resolve_ensemble,
    run_ensemble,
)
from ehakit.evidence import Ensemble, Member, apply_readings, save_ensemble
from ehakit.params import ParameterError
from ehakit.params.presets import DEFAULT_RIG, load_readings
from ehakit.sim.preflight import check_result, run_estimate_ratios

# --------------------------------------------------------------------------- statistics


def test_copies_of_one_value_give_a_zero_width_band_at_that_value():
    b = bands.band([0.7, 0.7, 0.7], [1.0, 2.0, 0.5], reference=0.7)
    assert b.low == b.median == b.high == 0.7
    assert b.position == "inside" and b.reference_quantile == 0.5 and b.missing == 0
    above = bands.band([0.7, 0.7], [1, 1], reference=0.9)
    below = bands.band([0.7, 0.7], [1, 1], reference=0.1)
    assert (above.position, above.reference_quantile) == ("above", 1.0)
    assert (below.position, below.reference_quantile) == ("below", 0.0)


def test_equal_weights_give_hazens_quantiles_and_weights_shift_them_by_the_midpoint_rule():
    rng = np.random.default_rng(3)
    v = rng.lognormal(size=41)
    q = [0.05, 0.5, 0.95]
    assert np.allclose(bands.weighted_quantile(v, np.ones_like(v), q),
                       np.quantile(v, q, method="hazen"))  # fmt: skip
    # a weight of 0 is an absent member; scaling every weight changes nothing
    w = rng.uniform(0.5, 2.0, v.size)
    w[8] = 0.0
    got = bands.weighted_quantile(v, w, q)
    assert np.allclose(got, bands.weighted_quantile(np.delete(v, 8), np.delete(w, 8), q))
    assert np.allclose(got, bands.weighted_quantile(v, 7 * w, q))
    # two members, weights 3 and 1: positions 0.375 and 0.875, the median a quarter on
    assert bands.weighted_quantile([1.0, 3.0], [3.0, 1.0], 0.5) == pytest.approx(1.5)
    assert bands.quantile_of(v, np.ones_like(v), v.max() + 1) == 1.0
    assert bands.quantile_of(v, np.ones_like(v), np.median(v)) == pytest.approx(0.5)


def test_a_diverged_member_is_left_out_of_the_band_and_counted_missing():
    b = bands.band([1.0, np.nan, 1.0, 1.0], [1, 1, 1, 1])
    assert b.low == b.high == 1.0 and b.missing == 0.25
    assert np.isnan(bands.band([np.nan], [1]).median)


def test_the_probability_of_being_lowest_counts_the_weight_of_the_rigs_it_wins():
    # rows: members; columns: controllers
    values = np.array([[1.0, 2.0, 3.0], [1.0, 0.5, 3.0], [np.nan, 4.0, 2.0], [2.0, 2.0, 5.0]])
    p = bands.lowest_probability(values, [1.0, 1.0, 2.0, 1.0])
    # member 0: c0; member 1: c1; member 2: c2 (NaN never wins); member 3: tie c0/c1
    assert p == pytest.approx(np.array([1 + 0.5, 1 + 0.5, 2]) / 5)
    assert p.sum() == pytest.approx(1.0)
    assert bands.order_probability(values, [1, 1, 2, 1], [0, 1, 2]) == pytest.approx(1 / 5)
    assert bands.effective_size([1, 1, 1, 1]) == 4 and bands.effective_size([1, 0, 0]) == 1


# --------------------------------------------------------------------------- runs


def _short(name: str, duration: float, window: float):
    return ek.load_scenario(name).with_overrides({"duration": duration, "eval_window": window})


SCENARIOS = [_short("slow-light", 3.0, 1.5), _short("fast-light", 3.0, 2.0)]


def _controllers():
    return {c: ek.make_controller(c) for c in ("esmobc", "pid", "stw")}


def test_copies_of_one_rig_give_zero_width_bands_equal_to_its_single_runs(tmp_path):
    ens = Ensemble(
        members=tuple(
            Member(f"m{i}", {"plant.Ct": 1e-14}, weight=w) for i, w in enumerate((1.0, 2.0, 0.5))
        ),
        base="table1",
    )
    runs = run_ensemble(ens, _controllers(), SCENARIOS, chunk_members=2)
    assert runs.problems == []
    rig = ek.load_rig("table1-low-leak")
    defaults = {}
    for si, scen in enumerate(SCENARIOS):
        for ci, c in enumerate(runs.controllers):
            single = ek.simulate(ek.make_controller(c), scen, rig)
            m = single.metrics()
            defaults.setdefault(scen.name, {})[c] = m
            for key in ("Me_deg", "mu_deg", "sigma_deg", "sat_frac"):
                assert np.all(runs.indexes[key][:, si, ci] == m[key]), (scen.name, c, key)
            want = np.degrees(single.error[single.eval_start :])
            picked = want[envelope_picks(want.size)]
            assert np.array_equal(runs.errors[(scen.name, c)][1], picked)
            ratios = run_estimate_ratios(single)
            for k, r in ratios.items():  # ESMOBC only: the estimate ratios from its full log
                assert runs.estimates[k][:, si, ci] == pytest.approx([r] * 3, rel=1e-12)
    section = ensemble_section(runs, SCENARIOS, defaults)
    for s, entries in section["cells"].items():
        for c, cell in entries.items():
            me = cell["Me_deg"]
            assert me["low"] == me["median"] == me["high"] == me["default_rig"], (s, c)
    assert runs.errors[("slow-light", "pid")].shape == (3, ENVELOPE_POINTS)


def test_one_controller_that_wins_on_every_rig_has_probability_one_and_a_mixed_set_its_share():
    """On Table 1 taken literally (truth = ESMOBC's model) ESMOBC beats PID and STW by far
    in every index (0.07 deg against several degrees); on the low-leak rig STW has the
    lowest slow-light error. Weights 1 + 1 (table1) and 2 (low leak): P = 1/2 each."""
    table1 = Member("t1", {"plant.Ct": 4.267e-12})
    ens = Ensemble(members=(table1, Member("t1b", {"plant.Ct": 4.267e-12})), base="table1")
    runs = run_ensemble(ens, _controllers(), SCENARIOS)
    for scen in SCENARIOS:
        rank = ranking(runs, scen)
        for short in ("Me", "mu", "sigma"):
            assert rank[short]["lowest"]["esmobc"] == 1.0, (scen.name, short)
        assert rank["paper_lowest_in_all"] == {"controllers": ["esmobc"], "probability": 1.0}
    mixed = Ensemble(
        members=(table1, Member("t1b", {"plant.Ct": 4.267e-12}),
                 Member("low", {"plant.Ct": 1e-14}, weight=2.0)),
        base="table1",
    )  # fmt: skip
    runs = run_ensemble(mixed, _controllers(), SCENARIOS[:1])
    low = ek.simulate(ek.make_controller("stw"), SCENARIOS[0], "table1-low-leak").metrics()
    esmobc = ek.simulate(ek.make_controller("esmobc"), SCENARIOS[0], "table1-low-leak").metrics()
    assert low["Me_deg"] < esmobc["Me_deg"]  # the premise: STW wins on the low-leak rig
    rank = ranking(runs, SCENARIOS[0])
    assert rank["Me"]["lowest"] == pytest.approx({"esmobc": 0.5, "pid": 0.0, "stw": 0.5})
    assert rank["paper_lowest_in_all"]["probability"] == pytest.approx(0.5)


def test_each_member_runs_the_baselines_with_its_own_reading_and_user_gains_win():
    readings = ({"pid": "deg-rpm", "stw": "deg-rad/s"}, {"pid": "rad-rad/s", "stw": "rad-rad/s"})
    ens = Ensemble(
        members=tuple(Member(f"m{i}", {"plant.Ct": 1e-13}, r) for i, r in enumerate(readings)),
        base="table1",
    )
    ctrls = {c: ek.make_controller(c) for c in ("pid", "stw")}
    scen = SCENARIOS[1]
    runs = run_ensemble(ens, ctrls, [scen])
    rig = ens.members[0].rig("table1")
    for i, r in enumerate(readings):
        for ci, c in enumerate(runs.controllers):
            single = ek.simulate(apply_readings(ctrls[c], r), scen, rig).metrics()
            assert runs.indexes["Me_deg"][i, 0, ci] == single["Me_deg"], (i, c)
    assert runs.indexes["Me_deg"][0, 0, 0] != runs.indexes["Me_deg"][1, 0, 0]  # it mattered
    # A controller whose gains the user gave keeps them on every member.
    mine = ek.make_controller("pid", Kp=5.0)
    fixed = run_ensemble(ens, {"pid": mine}, [scen], fixed=frozenset({"pid"}))
    want = ek.simulate(mine, scen, rig).metrics()["Me_deg"]
    assert np.all(fixed.indexes["Me_deg"][:, 0, 0] == want)


def test_a_run_that_several_members_share_is_simulated_once_and_copied(monkeypatch):
    """Three members on one rig, two readings of PID: ESMOBC runs once (no reading
    changes it), PID twice; every member's cells equal its own single runs."""
    from ehakit.comparison import members as ens_members

    rig = {"plant.Ct": 1e-14}
    ens = Ensemble(
        members=(Member("a", rig, {"pid": "deg-rpm"}), Member("b", rig, {"pid": "rad-rad/s"}),
                 Member("c", rig, {"pid": "deg-rpm"})),
        base="table1",
    )  # fmt: skip
    simulated = []

    def counting(runs, **options):
        simulated.extend(runs)
        return ek.simulate_batch(runs, **options)

    monkeypatch.setattr(ens_members, "simulate_batch", counting)
    ctrls = {c: ek.make_controller(c) for c in ("esmobc", "pid")}
    scen = SCENARIOS[1]
    runs = run_ensemble(ens, ctrls, [scen])
    units = sorted((r.controller.name, getattr(r.controller, "gain_units", "")) for r in simulated)
    esmobc_units = getattr(ctrls["esmobc"], "gain_units", "")
    assert units == [("esmobc", esmobc_units), ("pid", "deg-rpm"), ("pid", "rad-rad/s")]
    one = ens.members[0].rig("table1")
    for i, m in enumerate(ens.members):
        for ci, c in enumerate(runs.controllers):
            single = ek.simulate(apply_readings(ctrls[c], m.readings), scen, one).metrics()
            assert runs.indexes["Me_deg"][i, 0, ci] == single["Me_deg"], (m.name, c)
    assert np.array_equal(runs.errors[(scen.name, "pid")][0], runs.errors[(scen.name, "pid")][2])
    assert np.all(np.isfinite(runs.estimates["xhe"][:, 0, 0]))


def test_the_ensemble_warns_the_share_of_rigs_at_the_limit_and_with_estimates_that_miss():
    """Default rig (low leak): ESMOBC at the limit and its x^e explains nothing; Table 1
    literally: neither. Equal weights: 50 % of the rigs."""
    ens = Ensemble(
        members=(Member("low", {"plant.Ct": 1e-14}), Member("t1", {"plant.Ct": 4.267e-12})),
        base="table1",
    )
    scen = SCENARIOS[1]
    runs = run_ensemble(ens, {"esmobc": ek.make_controller("esmobc")}, [scen])
    for i, rig in enumerate(("table1-low-leak", "table1")):
        single = ek.simulate(ek.make_controller("esmobc"), scen, rig)
        assert bool(check_result(single)) == (i == 0)  # the premise, run by run
    section = ensemble_section(runs, [scen], {})
    share = section["warnings"][scen.name]["esmobc"]
    assert share["at_limit_share"] == 0.5 and share["estimate_misses_share"]["xhe"] == 0.5
    assert share["estimate_misses_share"]["xh2"] == 0.0
    lines = warning_lines(section)
    assert any("pump limit" in w and "50 % of the 2 rigs" in w for w in lines)
    assert any("xhe" in w and "50 %" in w for w in lines) and not any("xh2" in w for w in lines)


def test_a_member_the_pre_run_checks_refuse_is_left_out_and_reported():
    ens = Ensemble(
        members=(Member("ok", {"plant.Ct": 1e-14}),
                 Member("coarse", {"plant.Ct": 1e-14, "timing.substeps": 1.0})),
        base="table1",
    )  # fmt: skip
    runs = run_ensemble(ens, {"pid": ek.make_controller("pid")}, SCENARIOS[1:])
    assert {p["member"] for p in runs.problems} == {"coarse"}
    assert runs.problems[0]["kind"] == "refused" and "substeps" in runs.problems[0]["reason"]
    assert np.isnan(runs.indexes["Me_deg"][1, 0, 0]) and np.isfinite(runs.indexes["Me_deg"][0])
    section = ensemble_section(runs, SCENARIOS[1:], {})
    cell = section["cells"]["fast-light"]["pid"]["Me_deg"]
    assert cell["missing_share"] == 0.5 and cell["low"] == cell["high"]


def test_the_ensemble_figures_and_figs_8_to_10_render_with_runs_missing(tmp_path):
    """A member refused on every run, and an ESMOBC run that is missing or diverged: the
    figures are still drawn, with a note where a curve would be."""
    from ehakit.comparison import report
    from ehakit.comparison.figures import write_ensemble_figures

    ens = Ensemble(members=(Member("coarse", {"timing.substeps": 1.0}),), base="table1")
    scen = SCENARIOS[1]
    runs = run_ensemble(ens, {"pid": ek.make_controller("pid")}, [scen])
    assert runs.problems and not np.isfinite(runs.indexes["Me_deg"]).any()
    section = ensemble_section(runs, [scen], {})
    made = write_ensemble_figures(runs, section, tmp_path, {}, [scen])
    assert [p.name for p, _ in made] == ["ensemble_bands.png", "ensemble_errors_fast-light.png"]
    diverged = report.Outcome(scen, "esmobc", failure=ek.SimulationError("test", 1.5, [0] * 5))
    for i, oc in enumerate((None, diverged)):
        report.fig_estimate(oc, ("xh2", "xhe")[i]).savefig(tmp_path / f"est{i}.png")
    for path in [*(p for p, _ in made), tmp_path / "est0.png", tmp_path / "est1.png"]:
        data = path.read_bytes()
        assert data.startswith(b"\x89PNG") and len(data) > 5_000, path.name


# --------------------------------------------------------------------------- choosing one


def test_the_ensemble_option_resolves_none_a_file_and_a_missing_default(tmp_path, monkeypatch):
    import inspect

    from ehakit import cli
    from ehakit.comparison.document import DEFAULT_ENSEMBLE
    from ehakit.evidence import ensemble as store

    # the CLI's default is the shipped joint ensemble's name
    assert inspect.signature(cli.reproduce).parameters["ensemble"].default == DEFAULT_ENSEMBLE

    path = save_ensemble(
        Ensemble(members=(Member("a", {"plant.Ct": 1e-13}),)), tmp_path / "e.parquet"
    )
    ens, name, why = resolve_ensemble(str(path), "paper-evidence")
    assert name == str(path) and why == "" and ens.members[0].name == "a"
    assert resolve_ensemble("none", "paper-evidence")[0] is None
    monkeypatch.setattr(store, "shipped_ensembles", lambda: [])
    ens, name, why = resolve_ensemble("paper-evidence", "paper-evidence")
    assert ens is None and "no ensemble is installed" in why
    with pytest.raises(ParameterError, match="nosuch"):
        resolve_ensemble("nosuch", "paper-evidence")
    bad = save_ensemble(
        Ensemble(members=(Member("b", {"plant.nosuch": 1.0}),)), tmp_path / "b.parquet"
    )
    with pytest.raises(ParameterError, match="member b"):
        resolve_ensemble(str(bad), "paper-evidence")


def test_the_shipped_default_ensemble_runs_each_member_with_its_own_reading():
    """Whatever the package ships as the default ensemble (its numbers change with each
    calibration): it resolves, and two of its members, chosen to differ in PID's reading
    where they can, run PID with their own readings, equal to single runs."""
    from dataclasses import replace

    from ehakit.comparison.document import DEFAULT_ENSEMBLE
    from ehakit.evidence.ensemble import shipped_ensembles

    if DEFAULT_ENSEMBLE not in shipped_ensembles():
        pytest.skip("no default ensemble installed (reproduce then says so: tested above)")
    ens, name, why = resolve_ensemble(DEFAULT_ENSEMBLE, DEFAULT_ENSEMBLE)
    assert ens is not None and name == DEFAULT_ENSEMBLE and why == ""
    first = ens.members[0]
    other = next((m for m in ens.members[1:] if m.readings.get("pid") != first.readings.get("pid")),
                 ens.members[-1])  # fmt: skip
    pair = replace(ens, members=(first, other) if other is not first else (first,))
    scen = SCENARIOS[1]
    runs = run_ensemble(pair, {"pid": ek.make_controller("pid")}, [scen])
    for i, m in enumerate(pair.members):
        single = ek.simulate(apply_readings(ek.make_controller("pid"), m.readings), scen,
                             m.rig(pair.base)).metrics()  # fmt: skip
        assert runs.indexes["Me_deg"][i, 0, 0] == single["Me_deg"], m.name


def test_a_rig_files_readings_or_its_bases_go_with_it(tmp_path):
    mine = tmp_path / "mine.toml"
    mine.write_text('base = "table1"\n[plant]\nCt = 1e-13\n[readings]\npid = "deg-rpm"\n')
    assert load_readings(mine) == {"pid": "deg-rpm"}
    derived = tmp_path / "derived.toml"
    derived.write_text('base = "table1"\n[plant]\nCt = 2e-13\n')
    assert load_readings(derived) == {}  # table1 has no [readings]
    plain = tmp_path / "plain.toml"  # no base: the default rig's, readings included
    plain.write_text("[plant]\nCt = 2e-13\n")
    assert load_readings(plain) == load_readings(DEFAULT_RIG)
    wrong = tmp_path / "wrong.toml"
    wrong.write_text("[readings]\npid = 3\n")
    with pytest.raises(ParameterError, match="readings"):
        load_readings(wrong)
