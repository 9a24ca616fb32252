"""The posterior calibration against the paper's evidence (``ehakit.evidence``).

- each qualitative term on waveforms built to pass and to fail it;
- the tables likelihood against numerical integration over the scale;
- the prior's maps, the reading move, the batch reduction;
- known-rig recovery (small here, several seeds in the slow test);
- a conflict built on purpose (tables of one rig, statements true of another) is reported;
- an interrupted chain resumes to the very chain an uninterrupted run draws.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehakit.calibration.targets import Cell
from ehakit.control import make_controller
from ehakit.evidence import terms as T
from ehakit.evidence.likelihood import (
    SCALE_HI,
    SCALE_LO,
    Likelihood,
    tables_log_likelihood,
)
from ehakit.evidence.pipeline import calibrate, predict_esmobc
from ehakit.evidence.prior import PRIOR, Choice, Prior
from ehakit.evidence.report import Posterior, ensemble_of, interval
from ehakit.evidence.sampler import Budget, load_chain, reading_move, sample
from ehakit.params.presets import load_rig
from ehakit.scenario import load_scenario
from ehakit.sim.batch import RunSpec, simulate_batch
from ehakit.sim.kernel import COL

TS = 1e-3


def short_scenarios() -> dict:
    """The three scenarios, shortened: the reference ten times faster (slow) or twice
    (fast), one period in the index window."""
    out = {}
    for name, f, d, w in (("slow-light", 0.5, 4.0, 2.0), ("slow-heavy", 0.5, 4.0, 2.0),
                          ("fast-light", 1.0, 2.0, 1.0)):  # fmt: skip
        out[name] = load_scenario(name).with_overrides(
            {"duration": d, "eval_window": w, "reference.frequency_hz": f}
        )
    return out


def _term(name: str) -> T.Term:
    return next(t for t in T.TERMS if t.name == name)


# --------------------------------------------------------------------- the terms


def test_reversal_ratio_passes_on_peaks_at_reversals_and_fails_on_lag_errors():
    t = np.arange(0, 2.0, TS)
    rate = np.cos(np.pi * t)  # reversals at t = 0.5, 1.5 (rate 0)
    at_reversals = 0.01 * np.abs(np.sin(np.pi * t)) ** 200 + 0.001  # peaks where rate = 0
    lagging = 0.01 * np.abs(rate)  # a velocity lag: peaks at the fastest motion
    r = T.reversal_ratio(np.vstack([at_reversals, lagging]), np.vstack([rate, rate]))
    term = _term("reversal-peaks-pid")
    assert r[0] > 1.5 and term.passes(r[0])
    assert r[1] < 0.5 and not term.passes(r[1])
    assert term.log_likelihood(r[0]) > -0.05 > -5 > term.log_likelihood(r[1])


def test_harmonic_share_passes_a_periodic_command_and_fails_a_relay():
    t = np.arange(0, 2.0, TS)  # two periods of a 1 Hz reference
    smooth = 300 * np.sin(2 * np.pi * t) + 40 * np.sin(6 * np.pi * t) + 100
    relay = 2000 * np.sign(np.sin(2 * np.pi * 97 * t))  # chatter far above the reference
    share = T.harmonic_share(np.vstack([smooth, relay]), np.array([2.0, 2.0]))
    term = _term("fig11-periodic")
    assert share[0] > 0.99 and term.passes(share[0])
    assert share[1] < 0.05 and not term.passes(share[1])


def test_lift_ratio_passes_more_effort_when_rising():
    t = np.arange(0, 2.0, TS)
    rate = np.sin(2 * np.pi * t)
    lifting = np.where(rate > 0, 1.3, 1.0) * np.abs(rate) * 100
    lowering = np.where(rate > 0, 0.8, 1.0) * np.abs(rate) * 100
    r = T.lift_ratio(np.vstack([lifting, lowering]), np.vstack([rate, rate]))
    term = _term("fig11-lifting")
    assert r[0] == pytest.approx(1.3, rel=1e-2) and term.passes(r[0])
    assert r[1] == pytest.approx(0.8, rel=1e-2) and not term.passes(r[1])


def test_limit_term_fails_a_command_pinned_at_the_pump_limit():
    term = _term("fig11-off-the-limit")
    assert term.passes(0.0) and term.passes(0.04)
    assert not term.passes(0.06) and term.log_likelihood(0.4) < -15


def test_stw_ordering_terms_read_the_cells_they_quote():
    def stats(stw: float, pid: float, pidvff: float, scenario: str, index: str) -> dict:
        return {T.stat_key(scenario, c, index): v
                for c, v in (("stw", stw), ("pid", pid), ("pidvff", pidvff))}  # fmt: skip

    higher, mu, worst = (_term("table2-stw-Me-higher"), _term("table2-stw-mu-smaller"),
                         _term("table4-stw-worst-sigma"))  # fmt: skip
    # the paper's own Table 2: STW Me 1.62 > 1.61, 1.34; mu 0.27 < 0.89, 0.58
    assert higher.passes(higher.value(stats(1.6223, 1.6129, 1.3412, "slow-light", "Me")))
    assert not higher.passes(higher.value(stats(1.2, 1.6129, 1.3412, "slow-light", "Me")))
    assert mu.passes(mu.value(stats(0.2721, 0.8859, 0.5819, "slow-light", "mu")))
    assert not mu.passes(mu.value(stats(0.7, 0.8859, 0.5819, "slow-light", "mu")))
    assert worst.passes(worst.value(stats(1.41, 0.79, 0.69, "fast-light", "sigma")))
    assert not worst.passes(worst.value(stats(0.5, 0.79, 0.69, "fast-light", "sigma")))
    # a run that diverged fails the term
    assert not higher.passes(higher.value(stats(math.nan, 1.6, 1.3, "slow-light", "Me")))


def test_estimate_terms_pass_a_tracking_estimate_and_fail_one_that_explains_nothing():
    """ESMOBC's reduction on a built full log: the speed estimate equal to the truth
    passes Fig. 8's term, an estimate stuck at zero fails it (error ratio 1)."""
    scen = load_scenario("fast-light").with_overrides({"duration": 2.0, "eval_window": 2.0})
    n = scen.n_steps(TS)
    t = np.arange(n) * TS
    cols = {name: np.zeros((2, n)) for name in COL}
    omega = np.cos(np.pi * t)
    cols["t"][:] = t
    cols["omega"][:] = omega
    cols["xh2"][0] = omega  # follows the truth
    cols["u"][:] = 200 * np.sin(np.pi * t)
    for name in ("x3", "xh3"):
        cols[name][:] = np.sin(np.pi * t)
    cols["d2"][:] = cols["xhe"][:] = 1.0 + np.sin(np.pi * t)
    run = RunSpec(make_controller("esmobc"), scen, load_rig("table1"))
    window = T.Window([run, run], cols, np.zeros(2, dtype=int), TS, np.array([True, True]))
    got = T.esmobc_reduction(window)
    term = _term("fig8-estimate-xh2")
    assert got["err_xh2"][0] < 1e-12 and term.passes(got["err_xh2"][0])
    assert got["err_xh2"][1] == pytest.approx(1.0) and not term.passes(got["err_xh2"][1])
    assert got["harmonic_share"][0] > 0.99


# --------------------------------------------------------------------- likelihood, prior


def test_tables_likelihood_equals_the_integral_over_the_scale():
    from scipy.integrate import quad

    n = 27
    for J in (0.5, 8.3, 60.0):

        def integrand(log_s, J=J):
            s = math.exp(log_s)
            return math.exp(-n / 2 * math.log(2 * math.pi * s * s) - J / (2 * s * s))

        value, _ = quad(integrand, math.log(SCALE_LO), math.log(SCALE_HI), limit=200)
        expected = math.log(value / math.log(SCALE_HI / SCALE_LO))
        assert tables_log_likelihood(J, n) == pytest.approx(expected, rel=1e-6, abs=1e-6)
    assert tables_log_likelihood(8.3, n) > tables_log_likelihood(16.6, n) + 8


def test_prior_maps_its_cube_and_reads_choices_by_floor():
    prior = Prior()
    assert len(prior) >= 8 + 3  # >= 8 continuous or discrete rig values plus three readings
    for p in PRIOR:
        assert p.reason and len(p.reason) > 20
    z = np.full(len(prior), 0.999)
    overrides, readings = prior.decode(z)
    assert overrides["plant.Ct"] == pytest.approx(1e-11, rel=1e-2)
    assert overrides["sensor.delay_samples"] == 3
    assert set(readings) == {"pid", "pidvff", "stw"}
    back = prior.encode(overrides, readings)
    assert prior.decode(back) == (overrides, readings) or np.allclose(back, z, atol=0.2)
    choice = next(p for p in PRIOR if isinstance(p, Choice))
    assert [choice.from_unit(v) for v in (0.0, 0.249, 0.25, 0.9999)] == [0, 0, 1, 3]
    assert prior.log_prior(np.vstack([z, z + 0.01])).tolist() == [0.0, -np.inf]


def test_the_reading_move_redraws_one_reading_to_another_value():
    prior = Prior()
    move = reading_move(prior)
    rng = np.random.RandomState(3)
    coords = prior.draw(200, np.random.default_rng(0))
    new, factors = move.get_proposal(coords, rng)
    changed = np.flatnonzero(np.any(new != coords, axis=0))
    readings = [i for i, k in enumerate(prior.keys) if k.startswith("reading.")]
    assert set(changed) <= set(readings) and factors.tolist() == [0.0] * 200
    per_walker = (new != coords).sum(axis=1)
    assert per_walker.tolist() == [1] * 200
    for w in range(200):
        i = int(np.flatnonzero(new[w] != coords[w])[0])
        assert math.floor(new[w, i] * 4) != math.floor(coords[w, i] * 4)


def test_batch_reduction_sees_each_runs_window_and_marks_diverged_runs():
    scen = short_scenarios()["fast-light"]
    good = load_rig("table1")
    bad = good.with_overrides({"plant.Ja": 1e-9, "plant.Af": 1e4})  # breaks at once
    runs = [RunSpec(make_controller("pid", gain_units="deg-rpm"), scen, good),
            RunSpec(make_controller("pid", gain_units="deg-rpm"), scen, bad)]  # fmt: skip

    def reduce(window):
        return {"e_max": np.abs(window.columns["e1"]).max(axis=1)}

    table = simulate_batch(runs, reduce=reduce).table
    assert table["e_max"].iloc[0] == pytest.approx(math.radians(table["Me_deg"].iloc[0]))
    if table["diverged"].iloc[1]:
        assert math.isnan(table["e_max"].iloc[1])


# --------------------------------------------------------------------- recovery, conflict


def _known_cells(lk: Likelihood, z: np.ndarray) -> tuple[list[Cell], dict]:
    """The baseline cells and the statistics of the rig at ``z``, as 'paper' values."""
    outcome = lk.evaluate(z[None])[0]
    cells = [
        Cell(0, c.scenario, c.controller, c.index,
             outcome.stats[T.stat_key(c.scenario, c.controller, c.index)], "fit")
        for c in lk.cells
    ]  # fmt: skip
    return cells, outcome


def _recover(seed: int, known: dict, keys: list[str], budget: Budget, tmp_path):
    scen = short_scenarios()
    prior = Prior.subset(keys)
    probe = Likelihood(prior, "both", scenarios=scen)
    z0 = prior.encode(known, {})
    cells, outcome = _known_cells(probe, z0)
    terms = tuple(t for t in T.TERMS if t.passes(outcome.terms[t.name]))
    lk = Likelihood(prior, "both", cells=cells, scenarios=scen, terms=terms)
    sample(tmp_path / f"chain{seed}", lk, budget, seed=seed)
    post = Posterior.from_chain("both", prior, load_chain(tmp_path / f"chain{seed}"), budget)
    return prior, post, outcome, scen


def _check_recovery(prior, post, known, outcome, scen) -> dict:
    """Coverage of the identifiable parameters and of ESMOBC's held-out cells."""
    covered = {}
    for k in prior.keys:
        p = prior.parameters[prior.keys.index(k)]
        lo, _, hi = interval(post, k)
        width = p.to_unit(hi) - p.to_unit(lo)
        if width < 0.5:  # the data identify it: the interval spans < half the prior
            covered[k] = lo <= known[k] <= hi
    ens = ensemble_of(post, {}, members=24)
    rows = predict_esmobc(ens, scen)
    known_esmobc = predict_esmobc(ensemble_of_known(prior, known), scen)
    band = [r["q05"] * 0.999 <= k["q50"] <= r["q95"] * 1.001
            for r, k in zip(rows, known_esmobc, strict=True)]  # fmt: skip
    return {"covered": covered, "esmobc_band": band}


def ensemble_of_known(prior, known):
    from ehakit.evidence.ensemble import Ensemble, Member

    return Ensemble(members=(Member("known", dict(known)),), base="table1")


def test_known_rig_is_recovered_small(tmp_path):
    """Two parameters, short scenarios, a small budget: the 90 % intervals of the
    parameters the data identify cover the known rig, and the predicted ESMOBC band
    covers the known rig's ESMOBC cells."""
    known = {"plant.Ct": 6e-13, "plant.Af": 14.0}
    budget = Budget("test", walkers=8, steps=24, chunk=12, init_factor=8, ball=0.05)
    prior, post, outcome, scen = _recover(1, known, list(known), budget, tmp_path)
    got = _check_recovery(prior, post, known, outcome, scen)
    print({k: interval(post, k) for k in known}, got)
    assert got["covered"], "the data identify no parameter: the test would be vacuous"
    assert all(got["covered"].values()), got
    assert all(got["esmobc_band"]), got


@pytest.mark.slow
def test_known_rig_recovery_coverage_over_seeds(tmp_path):
    """Four parameters, five known rigs drawn from the prior (seeds 11-15): coverage of
    the identifiable parameters' 90 % intervals and of the ESMOBC cells, stated."""
    keys = ["plant.Ct", "plant.Af", "plant.Ba", "plant.driver_deadband"]
    prior = Prior.subset(keys)
    budget = Budget("test", walkers=12, steps=60, chunk=20, init_factor=8, ball=0.05)
    hits = total = band_hits = band_total = 0
    for seed in range(11, 16):
        z = prior.draw(1, np.random.default_rng(seed))[0]
        known, _ = prior.decode(z)
        pr, post, outcome, scen = _recover(seed, known, keys, budget, tmp_path)
        got = _check_recovery(pr, post, known, outcome, scen)
        hits += sum(got["covered"].values())
        total += len(got["covered"])
        band_hits += sum(got["esmobc_band"])
        band_total += len(got["esmobc_band"])
    print(f"coverage: {hits}/{total} identifiable parameters, {band_hits}/{band_total} ESMOBC")
    assert total >= 5 and hits / total >= 0.8
    assert band_hits / band_total >= 0.8


def test_a_conflict_built_on_purpose_is_reported(tmp_path):
    """Tables from a rig with a small leakage (ESMOBC at the pump limit there), statements
    true of Table 1's leakage (ESMOBC smooth): no sampled rig satisfies both, and the
    leakage carries the conflict."""
    scen = short_scenarios()
    prior = Prior.subset(["plant.Ct"])
    probe = Likelihood(prior, "both", scenarios=scen)
    cells, leaky = _known_cells(probe, prior.encode({"plant.Ct": 1e-13}, {}))
    other = probe.evaluate(prior.encode({"plant.Ct": 4.267e-12}, {})[None])[0]
    statements = tuple(
        t for t in T.TERMS if t.passes(other.terms[t.name]) and not t.passes(leaky.terms[t.name])
    )
    assert any(t.name == "fig11-off-the-limit" for t in statements)
    lks = {e: Likelihood(prior, e, cells=cells, scenarios=scen, terms=statements)
           for e in ("tables", "text", "both")}  # fmt: skip
    budget = Budget("test", walkers=6, steps=8, chunk=8, init_factor=2)
    doc = calibrate(tmp_path / "out", budget=budget, likelihoods=lks, scenarios=scen,
                    params=["plant.Ct"])  # fmt: skip
    a = doc["analysis"]
    assert a["conflict"] and a["rigs_satisfying_both"] == 0
    assert a["conflict_parameters"] == ["plant.Ct"]
    assert a["posteriors"]["tables"]["satisfies_text"] == 0.0
    assert a["posteriors"]["text"]["satisfies_tables"] == 0.0
    assert any("conflicts" in s for s in a["summary"])
    for name in ("paper-evidence", "paper-tables", "paper-text"):
        assert (tmp_path / "out" / "ensembles" / f"{name}.parquet").is_file()
        assert (tmp_path / "out" / "presets" / f"{name}.toml").is_file()
    assert (tmp_path / "out" / "corner.png").is_file()


def test_an_interrupted_chain_resumes_to_the_same_chain(tmp_path):
    scen = short_scenarios()
    prior = Prior.subset(["plant.Ct", "reading.pid"])
    budget = Budget("test", walkers=6, steps=4, chunk=2, init_factor=1)
    whole = Likelihood(prior, "both", scenarios=scen)
    sample(tmp_path / "whole", whole, budget, seed=5)

    class Interrupt(Exception):
        pass

    def stop_after_first_chunk(info):
        raise Interrupt

    part = Likelihood(prior, "both", scenarios=scen)
    with pytest.raises(Interrupt):
        sample(tmp_path / "part", part, budget, seed=5, progress=stop_after_first_chunk)
    assert load_chain(tmp_path / "part").steps == 2
    sample(tmp_path / "part", Likelihood(prior, "both", scenarios=scen), budget, seed=5,
           resume=True)  # fmt: skip
    a, b = load_chain(tmp_path / "whole"), load_chain(tmp_path / "part")
    assert np.array_equal(a.z, b.z) and np.array_equal(a.log_post, b.log_post)
    assert np.array_equal(a.blobs, b.blobs, equal_nan=True)
    from ehakit.evidence.sampler import ResumeError

    with pytest.raises(ResumeError, match="other settings"):
        sample(tmp_path / "part", Likelihood(prior, "tables", scenarios=scen), budget, seed=5,
               resume=True)  # fmt: skip


@pytest.mark.slow
def test_calibrate_command_smoke_runs_end_to_end(tmp_path):
    """``ehakit calibrate`` through the CLI on the real scenarios, one parameter, the smoke
    budget: every planned output appears, and --resume of the finished run rewrites the
    same summary sentences."""
    from typer.testing import CliRunner

    from ehakit.cli import app

    out = tmp_path / "cal"
    args = ["calibrate", "--out", str(out), "--budget", "smoke", "--params", "plant.Ct"]
    first = CliRunner().invoke(app, args)
    assert first.exit_code == 0, first.output
    for name in ("summary.json", "report.md", "corner.png"):
        assert (out / name).is_file()
    for name in ("paper-evidence", "paper-tables", "paper-text"):
        assert (out / "ensembles" / f"{name}.parquet").is_file()
    again = CliRunner().invoke(app, [*args, "--resume"])
    assert again.exit_code == 0, again.output
    assert [ln for ln in first.output.splitlines() if ln.startswith("- ")] == [
        ln for ln in again.output.splitlines() if ln.startswith("- ")
    ]
