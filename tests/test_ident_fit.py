"""Identification: replay, parameter recovery from a hidden rig, intervals, flags, hold-out.

The synthetic logs come from a hidden truth rig (the air-friction rig with plant values
changed), a quantised encoder with seeded noise, noisy pressure sensors, and PID tracking
an experiment written by ``ehakit excite``: the closed-loop case a user records.
"""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from typer.testing import CliRunner

import ehakit as ek
from ehakit.cli import app
from ehakit.ident.fit import build_problem, fit_percent, states_only
from ehakit.ident.logs import Log, read_log
from ehakit.ident.pipeline import identify
from ehakit.ident.replay import Replayer
from ehakit.ident.space import parse_params
from ehakit.ident.uncertainty import Z95
from ehakit.plant import initial_state, pack_plant
from ehakit.reference import Sine
from ehakit.scenario import load_scenario

runner = CliRunner()
PRESSURE_NOISE = 2e4  # Pa
# The hidden rig differs from its base rig in exactly the parameters identified: a
# parameter left out but wrong biases the others (the intervals are conditional on the
# rest of the model; docs/identification.md shows the effect).
TRUTH = {
    "plant.Ct": 3.0e-12,
    "plant.Af": 14.5,
    "plant.Dp": 1.25 * 0.1544e-7,
    "plant.Ja": 0.32,
    "sensor.noise_std": 3e-4,
}
RECOVER = "Ct,Af,Dp,Ja"
# Base of the hidden rig and of the search: Table 1 + entrained air + friction ±20 %.
BASE = "air-friction-rig"


def truth_rig() -> ek.Rig:
    return ek.load_rig(BASE).with_overrides(TRUTH)


def excite(tmp_path, name, *args) -> ek.Scenario:
    out = tmp_path / f"{name}.toml"
    result = runner.invoke(app, ["excite", "--out", str(out), *args])
    assert result.exit_code == 0, result.output
    return load_scenario(out)


def record(scen, rig, seed, pressures=True, res=None) -> Log:
    """Run PID on the hidden rig; log what a rig computer logs (noisy angle and pressures)."""
    res = res or ek.simulate(ek.make_controller("pid"), scen, rig, seed=seed)
    rng = np.random.default_rng(1000 + seed)
    n = len(res["t"])
    p1 = res["p1"] + rng.normal(0.0, PRESSURE_NOISE, n) if pressures else None
    p2 = res["p2"] + rng.normal(0.0, PRESSURE_NOISE, n) if pressures else None
    return Log(f"{scen.name}-seed{seed}", res["t"], res["u"], res["y"], p1, p2, res["ref"])


def test_replay_is_the_simulator_bit_for_bit(default_rig):
    """One segment over the whole run, replayed in lanes (with other jobs beside it),
    equals the simulator's log; so does the split step at zero actuation delay."""
    res = ek.simulate(ek.make_controller("pid"), "fast-light", default_rig)
    p = pack_plant(dataclasses.replace(default_rig.plant, mass=1.0))
    x0 = np.array([[res[c][0] for c in ("theta", "omega", "p1", "p2", "pump_speed")]])
    n = len(res["t"])
    u = res["u"][:-1].copy()
    r = Replayer(u, np.r_[0.0, u[:-1]], np.zeros(n - 1), np.array([0]), np.array([n - 1]),
                 1e-3, 10, workers=2)  # fmt: skip
    other = pack_plant(dataclasses.replace(default_rig.plant, mass=1.0, Ba=12.0))
    rep = r.run(np.stack([p, other, p]), x0, d_job=np.array([0.0, 0.0, 1e-9]))
    assert rep.ok.all()
    # The state after the last replayed sample is the simulator's next row (the ideal
    # motor's pump speed is set from the next command, so it is left out).
    assert np.array_equal(rep.x_end[0, 0, :4], [res[c][-1] for c in ("theta", "omega", "p1", "p2")])
    assert np.array_equal(rep.out[0, :, 0], res["theta"][:-1])
    assert np.array_equal(rep.out[0, :, 2], res["p2"][:-1])
    assert not np.array_equal(rep.out[1, :, 0], rep.out[0, :, 0])  # its own plant
    # A delay of 1 ns (the split step: one step of 1 ns, then ten of h) moves the angle by
    # about the command's change times 1 ns, far below anything measured.
    assert np.max(np.abs(rep.out[2, :, 0] - res["theta"][:-1])) < 1e-8


def test_actuation_delay_applies_the_command_late(default_rig):
    """With a delay d every sample starts on the previous command: a step of u at sample
    k reaches the pump d later; the replay with d equals a replay at 10x the sample rate
    whose command switches at the right sub-sample."""
    p = pack_plant(dataclasses.replace(default_rig.plant, mass=1.0))
    n = 400
    u = np.where(np.arange(n) >= 100, 400.0, 100.0)
    x0 = initial_state(default_rig.plant, 0.6)[None]
    d = 3e-4
    coarse = Replayer(u, np.r_[u[0], u[:-1]], np.zeros(n), np.array([0]), np.array([n]),
                      1e-3, 10).run(p[None], x0, d_job=np.array([d]))  # fmt: skip
    fine_u = np.repeat(u, 10)
    shift = 3  # 0.3 ms in 0.1-ms samples: each command starts 3 fine samples late
    fine_u = np.r_[np.full(shift, u[0]), fine_u[:-shift]]
    fine = Replayer(fine_u, np.r_[u[0], fine_u[:-1]], np.zeros(10 * n), np.array([0]),
                    np.array([10 * n]), 1e-4, 1).run(p[None], x0)  # fmt: skip
    np.testing.assert_allclose(coarse.out[0, :, 0], fine.out[0, ::10, 0], rtol=0, atol=1e-9)
    undelayed = Replayer(u, u, np.zeros(n), np.array([0]), np.array([n]), 1e-3, 10).run(p[None], x0)
    # ... and differs from the replay without delay (2.2e-6 rad here: the shaft is slow
    # to follow the step, so the 0.3 ms shift is a small share of its motion).
    assert np.max(np.abs(undelayed.out[0, :, 0] - coarse.out[0, :, 0])) > 1e-6


@pytest.fixture(scope="module")
def recovered(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ident")
    rig = truth_rig()
    scen = excite(tmp, "fit", "--duration", "12", "--f-min", "0.17", "--f-max", "1.5")
    hold = excite(tmp, "hold", "--kind", "prbs", "--duration", "10", "--f-min", "0.2",
                  "--seed", "3")  # fmt: skip
    fit_log, hold_log = record(scen, rig, seed=1), record(hold, rig, seed=2)
    base = ek.load_rig(BASE)
    ident = identify([fit_log], base, parse_params(RECOVER), [hold_log])
    return ident, rig, hold_log


def test_identifiable_parameters_within_10_percent(recovered):
    ident, rig, _ = recovered
    found = {r.name: r for r in ident.params}
    assert all(r.identifiable for r in found.values()), [(r.name, r.reason) for r in found.values()]
    # The model is the truth's: the adequacy check must not fire (no false alarm).
    assert ident.adequacy.adequate, ident.adequacy.message()
    for name, r in found.items():
        true = getattr(rig.plant, name)
        assert abs(r.value / true - 1) < 0.10, (name, r.value, true)
        assert r.ci95[0] < r.value < r.ci95[1]
    # Each interval is its own parameter's exp(ln v ± 1.96 σ) (not another's width).
    unc = ident.uncertainty
    for i, r in enumerate(ident.params):
        half = math.log(r.ci95[1] / r.ci95[0]) / 2
        assert half == pytest.approx(Z95 * unc.sigma_ln[i], rel=1e-9), r.name
        assert math.log(r.value) == pytest.approx(math.log(r.ci95[0]) + half, rel=1e-9)
    assert ident.fit["fit_percent"] > 95.0


def test_identified_rig_predicts_the_holdout(recovered):
    ident, rig, hold_log = recovered
    truth_prob = build_problem([hold_log], rig.with_overrides({"plant.mass": 1.0}), [])
    truth_prob.sigma = ident.holdout_problem.sigma
    predicted = states_only(truth_prob, np.zeros(0), {}).out[:, 0]
    truth_fit = fit_percent(truth_prob.meas[:, 0], predicted)
    assert ident.holdout["fit_percent"] > truth_fit - 5.0, (ident.holdout, truth_fit)


def test_parameter_without_information_is_flagged():
    """A log that never reverses: the fast friction width tau1 (friction builds up within
    1/tau1 = 10 mrad/s) never acts, so the log cannot determine it. (The hidden rig differs
    from the base in Dp only: the other values cannot be fitted from this log either.)"""
    rig = ek.load_rig(BASE).with_overrides(
        {"plant.Dp": TRUTH["plant.Dp"], "sensor.noise_std": 3e-4}
    )
    ramp = Sine(amplitude_deg=60.0, frequency_hz=1 / 20, offset_deg=60.0)
    scen = ek.Scenario(name="one-way", reference=ramp, duration=10.0, eval_window=10.0)
    res = ek.simulate(ek.make_controller("pid"), scen, rig, seed=4)
    log = record(scen, rig, seed=4, res=res)
    keep = slice(3000, 7000)  # moving up at > 0.25 rad/s throughout
    assert res["omega"][keep].min() > 0.25
    one_way = Log("one-way", log.t[keep], log.u[keep], log.y[keep], log.p1[keep], log.p2[keep])
    base = ek.load_rig(BASE)
    ident = identify([one_way], base, parse_params("Dp,tau1"))
    found = {r.name: r for r in ident.params}
    assert not found["tau1"].identifiable
    assert found["tau1"].value == base.plant.tau1  # the base value, never a fitted guess
    lo, hi = found["tau1"].ci95
    assert hi / lo > 1.2 / 0.8
    assert found["Dp"].identifiable
    assert abs(found["Dp"].value / rig.plant.Dp - 1) < 0.1


def test_cli_writes_a_rig_every_command_accepts(tmp_path):
    rig = ek.load_rig(BASE).with_overrides(
        {k: TRUTH[k] for k in ("plant.Dp", "plant.Ct", "sensor.noise_std")}
    )
    scen = excite(tmp_path, "cli", "--duration", "6", "--f-min", "0.34")
    res = ek.simulate(ek.make_controller("pid"), scen, rig, seed=7)
    res.to_csv(tmp_path / "log.csv")
    out = tmp_path / "ident"
    args = ["identify", str(tmp_path / "log.csv"), "--out", str(out), "--params", "Dp,Ct",
            "--base", BASE]  # fmt: skip
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    doc = json.loads((out / "identification.json").read_text())
    assert set(doc) == {
        "parameters", "fit", "holdout", "correlations", "adequacy", "combinations",
        "trustworthy",
    }  # fmt: skip
    assert set(doc["parameters"]) == {"Dp", "Ct"}
    for entry in doc["parameters"].values():
        assert set(entry) == {
            "value", "ci95", "ci95_robust", "identifiable", "unit", "estimate", "base",
            "reason", "of",
        }  # fmt: skip
    assert doc["adequacy"]["adequate"] is True and doc["trustworthy"] is True
    assert set(doc["fit"]) == {"rmse_deg", "fit_percent"} and doc["holdout"] is None
    assert np.array(doc["correlations"]).shape == (2, 2)
    twin = ek.load_rig(out / "identified.toml")
    assert twin.plant.Dp == pytest.approx(doc["parameters"]["Dp"]["value"])
    assert twin.plant.Af == ek.load_rig(BASE).plant.Af  # not identified: kept
    for f in ("report.md", "fit.png", "residuals.png", "correlations.png"):
        assert (out / f).is_file()
    md = (out / "report.md").read_text()
    assert md.startswith("# Identification report\n\nLogs: `") and "**Warning" not in md
    assert "| parameter | value used | 95 % interval (noise) |" in md
    dp = doc["parameters"]["Dp"]
    assert f"| Dp | {dp['value']:.5g} | [{dp['ci95'][0]:.5g}, {dp['ci95'][1]:.5g}] |" in md
    assert "\n| angle | " in md and "\n![fit.png](fit.png)\n" in md
    assert "identified parameters" in result.output and "Dp" in result.output
    result = runner.invoke(app, ["simulate", "-c", "pid", "-s", "fast-light", "--rig",
                                 str(out / "identified.toml")])  # fmt: skip
    assert result.exit_code == 0, result.output
    # Never over a non-empty directory without --force; --force never over a user's file.
    assert runner.invoke(app, args).exit_code == 2
    (out / "notes.txt").write_text("mine")
    assert runner.invoke(app, [*args, "--force"]).exit_code == 0  # replaces ehakit's own files
    assert (out / "notes.txt").read_text() == "mine"
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "report.md").write_text("my notes")  # a name identify writes, but the user's
    out_arg = args.index("--out") + 1
    result = runner.invoke(app, [*args[:out_arg], str(mine), *args[out_arg + 1 :], "--force"])
    assert result.exit_code == 2 and "not written by ehakit" in result.output
    assert (mine / "report.md").read_text() == "my notes"


# An effect the fitted model lacks: a 2 ms motor lag (the base rig's motor is ideal, and
# motor_time_constant is not among the parameters fitted).
MODEL_ERROR = {"plant.motor_time_constant": 2e-3}


def coverage_under_model_error(tmp_path, seeds):
    """Per parameter: (robust intervals holding the truth, noise-only ones holding it,
    times identifiable) over seeded 12-s logs of the hidden rig with MODEL_ERROR, and how
    often the adequacy check fired."""
    rig = truth_rig().with_overrides(MODEL_ERROR)
    scen = excite(tmp_path, "lag", "--duration", "12", "--f-min", "0.17", "--f-max", "1.5")
    base = ek.load_rig(BASE)
    counts = {name: [0, 0, 0] for name in RECOVER.split(",")}
    fired = 0
    for seed in seeds:
        log = record(scen, rig, seed=200 + seed)
        ident = identify([log], base, parse_params(RECOVER), search=False)
        fired += not ident.adequacy.adequate
        for r in ident.params:
            true = getattr(rig.plant, r.name)
            c = counts[r.name]
            c[0] += r.identifiable and r.ci95_robust[0] <= true <= r.ci95_robust[1]
            c[1] += r.identifiable and r.ci95[0] <= true <= r.ci95[1]
            c[2] += r.identifiable
    return counts, fired


def test_robust_intervals_survive_a_missing_motor_lag(tmp_path):
    """Three seeds of the slow test below: the adequacy check fires every time, the robust
    intervals of every identifiable parameter hold the truth, and the noise-only ones
    (the effect biases Ct, Dp by about 1 % and Ja by 2-3 %) mostly do not."""
    counts, fired = coverage_under_model_error(tmp_path, range(3))
    assert fired == 3
    for name, (robust, _, identifiable) in counts.items():
        assert robust == identifiable, (name, counts)
    assert sum(c[1] for c in counts.values()) <= 3, counts  # of 12 noise-only intervals


@pytest.mark.slow
def test_robust_intervals_cover_under_model_error_20_seeds(tmp_path):
    """20 seeded logs with a 2 ms motor lag the model does not fit: for each identifiable
    parameter the robust 95 % intervals hold the truth at least 17 times, and the adequacy
    check fires on every log."""
    counts, fired = coverage_under_model_error(tmp_path, range(20))
    print(f"coverage under a 2 ms motor lag: {counts} (robust, noise-only, identifiable); "
          f"adequacy fired {fired}/20")  # fmt: skip
    assert fired == 20, counts
    for name, (robust, _, identifiable) in counts.items():
        assert identifiable >= 17 and robust >= 17, (name, counts)


@pytest.mark.slow
def test_intervals_cover_the_truth(tmp_path):
    """Over 20 seeded repeats (noise and pressure noise), 95 % intervals hold the truth >= 17."""
    rig = truth_rig()
    scen = excite(tmp_path, "cover", "--duration", "12", "--f-min", "0.17", "--f-max", "1.5")
    base = ek.load_rig(BASE)
    hits = {name: 0 for name in RECOVER.split(",")}
    for seed in range(20):
        ident = identify([record(scen, rig, seed=100 + seed)], base, parse_params(RECOVER))
        for r in ident.params:
            true = getattr(rig.plant, r.name)
            hits[r.name] += int(r.identifiable and r.ci95[0] <= true <= r.ci95[1])
    assert all(h >= 17 for h in hits.values()), hits


def test_interval_widths_match_the_scatter(recovered, tmp_path):
    """The default run's check of the intervals against the truth: the fixture's log and
    two more seeds of the same 12-s experiment give 12 errors in units of each
    parameter's own σ (ln scale). With right intervals their RMS² is about χ²₁₂/12 (RMS
    < 0.4: probability 5e-4; > 1.8: 1e-4, were they independent) and no error is beyond
    3.5 σ (5e-3 for 12). Coarse: intervals a few times too narrow or too wide fail it;
    the 20-seed coverage test (slow) is the fine one."""
    ident, rig, _ = recovered
    scen = excite(tmp_path, "scatter", "--duration", "12", "--f-min", "0.17", "--f-max", "1.5")
    base = ek.load_rig(BASE)
    runs = [ident] + [
        identify([record(scen, rig, seed=seed)], base, parse_params(RECOVER), search=False)
        for seed in (300, 301)
    ]
    z = []
    for run in runs:
        for i, r in enumerate(run.params):
            assert r.identifiable, (r.name, r.reason)
            z.append(math.log(r.value / getattr(rig.plant, r.name)) / run.uncertainty.sigma_ln[i])
    rms = math.sqrt(np.mean(np.square(z)))
    assert 0.4 < rms < 1.8 and max(map(abs, z)) < 3.5, np.round(z, 2)


def test_read_back_a_written_log(tmp_path):
    rig = truth_rig()
    res = ek.simulate(ek.make_controller("pid"), "fast-light", rig)
    res.to_csv(tmp_path / "x.csv")
    log = read_log(tmp_path / "x.csv")
    assert math.isclose(log.sample_time, 1e-3)


def test_angle_only_log(tmp_path):
    """A rig without pressure sensors: the angle alone still gives the pump displacement."""
    rig = ek.load_rig(BASE).with_overrides(
        {"plant.Dp": TRUTH["plant.Dp"], "sensor.noise_std": 3e-4}
    )
    scen = excite(tmp_path, "angle", "--duration", "6", "--f-min", "0.34")
    log = record(scen, rig, seed=9, pressures=False)
    assert not log.has_pressures
    ident = identify([log], ek.load_rig(BASE), parse_params("Dp"))
    (dp,) = ident.params
    assert dp.identifiable and abs(dp.value / rig.plant.Dp - 1) < 0.10
    assert dp.ci95[0] <= rig.plant.Dp <= dp.ci95[1]


def test_angle_only_from_a_start_100x_away_in_leakage(tmp_path):
    """The paper's sensors (an encoder, nothing else) and a rig far from the start: the
    truth has 100x table1-low-leak's leakage and twice its friction. From table1-low-leak
    (global stage on): no error, every parameter reported identifiable is within 10 % of
    the truth, every other one keeps its base value, and a fit that determines nothing
    says the model does not explain the log.

    The issue's aim, the leakage among the identifiable, is not met yet (xfail below):
    measured in three runs on this log, Ct's estimate ends at 1.4e-11 (truth 1e-12) with an
    interval of x/÷20.7, correlated with Af (-0.93), and is flagged; on a log of the same
    design written by a script, the global stage landed in the friction-leakage basin
    (Ct 3e-13, Ba 71, Af 59; angle residual 26x the noise), all three flagged and kept."""
    base = ek.load_rig("table1-low-leak")
    truth = base.with_overrides({"plant.Ct": 1e-12, "plant.Ba": 20.0, "plant.Af": 20.0})
    scen = excite(tmp_path, "far", "--duration", "30", "--f-min", "0.1", "--rig",
                  "table1-low-leak")  # fmt: skip
    res = ek.simulate(ek.make_controller("pid"), scen, truth, seed=3)
    log = Log("angle-only", res["t"], res["u"], res["y"])  # quantised angle, no pressures
    ident = identify([log], base, parse_params("Ct,Ba,Af"))
    found = {r.name: r for r in ident.params}
    for r in ident.params:
        if r.identifiable:
            true = getattr(truth.plant, r.name)
            assert abs(r.value / true - 1) < 0.10, (r.name, r.value, true)
        else:
            assert r.value == getattr(base.plant, r.name)  # kept at the base value
    if not any(r.identifiable for r in ident.params):
        assert not ident.adequacy.adequate and not ident.trustworthy
    if not found["Ct"].identifiable:
        pytest.xfail(f"angle-only leakage from 100x away not recovered: {found['Ct'].reason}")


def test_a_search_cut_short_is_not_called_adequate(monkeypatch):
    """A fit that stops at its iteration limit leaves residuals no model is judged by: the
    adequacy check says so, the identification is not trustworthy (measured: the 60-s
    benchmark from 100x away in leakage stopped at 25 + 15 iterations with values 7-40 %
    off, residuals at 1.1x the noise)."""
    from ehakit.ident.fit import Fitter

    run = Fitter.run

    def cut_short(self, *args, **kwargs):
        return dataclasses.replace(run(self, *args, **kwargs), converged=False)

    monkeypatch.setattr(Fitter, "run", cut_short)
    rig = ek.load_rig(BASE).with_overrides(
        {"plant.Dp": TRUTH["plant.Dp"], "sensor.noise_std": 3e-4}
    )
    ramp = Sine(amplitude_deg=60.0, frequency_hz=1 / 20, offset_deg=60.0)
    scen = ek.Scenario(name="one-way", reference=ramp, duration=6.0, eval_window=6.0)
    log = record(scen, rig, seed=4)
    ident = identify([log], ek.load_rig(BASE), parse_params("Dp"), search=False)
    assert not ident.adequacy.adequate and not ident.trustworthy
    assert "iteration limit before converging" in ident.adequacy.message()
