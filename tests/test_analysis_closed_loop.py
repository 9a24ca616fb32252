"""The linearised sampled loop: its numbers against the nonlinear loop and ehakit.simulate.

"Nonlinear map" below is LoopMap.run, the compiled loop test_analysis_loop checks against
ehakit.simulate sample for sample; it can start from an operating point, which
ehakit.simulate (always from rest) cannot. Where a start from rest suffices, the test uses
ehakit.simulate itself. The encoder is ideal throughout (the linearisation's assumption).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import ehakit as ek
from ehakit.analysis.boundary_layer import max_stable_sample_time, model_slopes
from ehakit.analysis.linearize import SLOW_RATE, jacobian, margins
from ehakit.analysis.operating import (
    sample_time_sweep,
    simulated_points,
    sliding_point,
    sliding_scenario,
)
from ehakit.params.rig import ModelParams
from ehakit.scenario import load_scenario

ANGLE = math.radians(35.0)


@pytest.fixture(scope="module")
def rig():
    return ek.load_rig("air-friction-rig").with_overrides({"sensor.counts_per_rev": 0})


@pytest.fixture(scope="module")
def esmobc():
    # The ESMO with ten Euler steps per sample (the default before issue 15): these margins
    # and sample-time limits are those of that observer. With the default one step, holding
    # still is linearly unstable at 1 ms (friction slope -3840 1/s, see observers/esmo.py).
    return ek.make_controller("esmobc", **{"observer.substeps": 10})


def scaled(lin, M):
    return M * lin.scale[None, :] / lin.scale[:, None]


def dominant_growth(op, n, size=1e-7):
    """Perturb the operating point along the dominant eigenvector (real part, scaled size
    ``size``), run the nonlinear map ``n`` samples with and without it; return the growth
    of the difference and |λ| of that mode."""
    lin = op.linearize(split=False)
    ev, V = np.linalg.eig(scaled(lin, lin.Phi))
    fast = np.abs(ev - 1.0) >= SLOW_RATE * lin.ts
    i = int(np.argmax(np.where(fast, np.abs(ev), -1.0)))
    v = np.real(V[:, i])
    v = v / np.abs(v).max() * size
    loop, z0 = op.loop, op.loop.pack(op.state)
    a = loop.run(op.state, n)
    b = loop.run(loop.unpack(z0 + v * lin.scale, op.state), n)
    d = (loop.pack(b) - loop.pack(a)) / lin.scale
    return np.linalg.norm(d) / np.linalg.norm(v), abs(ev[i])


def test_plant_and_controller_parts_compose_to_the_full_jacobian(esmobc, rig):
    # Φ = [[Ap + Bp Dc Cp, Bp Cc], [Bc Cp, Ac]]: two independent finite differences agree
    # to 1e-6 of the largest scaled entry (differencing error ~ step² ~ 1e-8).
    for rate in (0.0, 1.0):
        lin = sliding_point(esmobc, rig, ANGLE, rate, 1.0).linearize()
        a, b = scaled(lin, lin.Phi), scaled(lin, lin.composed_phi())
        assert np.abs(a - b).max() <= 1e-6 * np.abs(a).max()


def test_jacobian_does_not_depend_on_the_difference_step(esmobc, rig):
    op = sliding_point(esmobc, rig, ANGLE, 1.0, 1.0)
    j1 = scaled(op.linearize(), jacobian(op.loop, op.state, 1e-4))
    j2 = scaled(op.linearize(), jacobian(op.loop, op.state, 1e-5))
    assert np.abs(j1 - j2).max() <= 1e-5 * np.abs(j1).max()


@pytest.mark.parametrize(("scenario", "t"), [("fast-light", 5.5), ("slow-light", 25.0)])
def test_linear_map_predicts_a_small_perturbation_over_ten_samples(esmobc, rig, scenario, t):
    # Along the run itself (time-varying: the product of the per-sample Jacobians), a
    # perturbation of 1e-6 typical sizes evolves as the linearisation says, to 1e-3 of its
    # size over ten samples, also inside the slow scenario's stick-slip.
    loop, (state,) = simulated_points(esmobc, load_scenario(scenario), rig, [t])
    scale = loop.typical_scale()
    delta = 1e-6 * scale * np.random.default_rng(0).standard_normal(scale.size)
    a, b = state, loop.unpack(loop.pack(state) + delta, state)
    predicted = delta.copy()
    for _ in range(10):
        predicted = jacobian(loop, a) @ predicted
        a, b = loop.run(a, 1), loop.run(b, 1)
    actual = loop.pack(b) - loop.pack(a)
    err = np.linalg.norm((actual - predicted) / scale)
    assert err <= 1e-3 * np.linalg.norm(predicted / scale)


def test_statespace_export_is_the_linearisation(esmobc, rig):
    ct = pytest.importorskip("control")
    lin = sliding_point(esmobc, rig, ANGLE, 0.0, 1.0).linearize()
    cl = lin.closed_loop_ss()
    assert isinstance(cl, ct.StateSpace) and cl.dt == lin.ts
    np.testing.assert_array_equal(cl.A, lin.Phi)
    # closing the exported loop gain reproduces Φ's spectrum
    poles = ct.feedback(lin.loop_ss(), 1).poles()
    want = np.sort(np.abs(lin.eigenvalues))[::-1][:6]
    np.testing.assert_allclose(np.sort(np.abs(poles))[::-1][:6], want, rtol=1e-7)
    # the margins' crossover frequencies are where python-control's own frequency response
    # of the exported loop crosses |L| = 1 and -180°
    m = margins(lin)
    Lu = lin.loop_ss()
    at_gain = complex(Lu(np.exp(1j * m.w_gain * lin.ts)))
    at_phase = complex(Lu(np.exp(1j * m.w_phase * lin.ts)))
    assert abs(at_gain) == pytest.approx(1.0, rel=1e-3)
    assert at_phase.real == pytest.approx(-1.0 / m.gain_margin, rel=1e-3)
    assert abs(at_phase.imag) < 1e-3 * abs(at_phase.real)
    assert math.degrees(np.angle(at_gain)) + 180.0 == pytest.approx(m.phase_margin, abs=0.05)


@pytest.mark.parametrize("factor", [0.97, 1.03])
def test_gain_margin_predicts_the_pump_gain_that_destabilises(esmobc, rig, factor):
    # Sliding at 1 rad/s the loop has GM ≈ 1.10 (at the hydraulic mode, ~190 rad/s).
    # Scaling the truth pump displacement by the factor GM·(1 ∓ 3 %) scales the loop gain
    # at the plant input by it: the re-solved loop is stable / unstable, and a perturbation
    # along its dominant mode decays / grows in the nonlinear loop.
    gm = margins(sliding_point(esmobc, rig, ANGLE, 1.0, 1.0).linearize()).gain_margin
    assert 1.05 < gm < 1.2
    scaled_rig = rig.with_overrides({"plant.Dp": rig.plant.Dp * factor * gm})
    op = sliding_point(esmobc, scaled_rig, ANGLE, 1.0, 1.0)
    growth, rho = dominant_growth(op, 300)
    assert (rho > 1.0) == (factor > 1.0)
    assert (growth > 1.0) == (factor > 1.0)


@pytest.mark.parametrize("delay", [14, 18])
def test_phase_margin_predicts_the_delay_that_destabilises(esmobc, rig, delay):
    # Holding still: PM ≈ 19° at ω_gc ≈ 21 rad/s, so a delay of PM/(ω_gc Ts) ≈ 15.9 samples
    # reaches -1. The radius crosses 1 between 15 and 16 samples of computation delay; a
    # perturbation of the nonlinear loop decays at 14 and grows at 18.
    m = margins(sliding_point(esmobc, rig, ANGLE, 0.0, 1.0).linearize())
    margin = math.radians(m.phase_margin) / (m.w_gain * rig.timing.sample_time)
    assert 15.0 < margin < 16.5

    def op(d):
        return sliding_point(esmobc, rig.with_overrides({"sensor.delay_samples": d}), ANGLE,
                             0.0, 1.0)  # fmt: skip

    assert op(math.floor(margin)).linearize(split=False).spectral_radius < 1.0
    assert op(math.ceil(margin)).linearize(split=False).spectral_radius > 1.0
    growth, rho = dominant_growth(op(delay), 3000)
    assert (growth > 1.0) == (delay > margin) == (rho > 1.0)


@pytest.fixture(scope="module")
def standstill_sweep(esmobc, rig):
    return sample_time_sweep(esmobc, rig, ANGLE, 0.0, 1.0)


def test_standstill_ts_max_is_the_observer_euler_limit(standstill_sweep):
    # Holding still, the closed loop loses stability exactly where the ESMO's Euler steps
    # do on the friction slope at zero speed (boundary-layer analysis, 2·10/3840 s).
    bl = max_stable_sample_time(120.0, 250.0, 10, model_slopes(ModelParams(), ANGLE, 0.0))
    assert standstill_sweep.ts_max == pytest.approx(bl, rel=2e-3)


@pytest.mark.parametrize("factor", [0.95, 1.05])
def test_standstill_ts_max_simulation_converges_below_and_oscillates_above(
    esmobc, rig, standstill_sweep, factor
):
    # ehakit.simulate holding 35° from rest at Ts = Ts_max·(1 ∓ 5 %): below, the velocity
    # estimate settles (its amplitude falls 10x between 1-2 s and 8-10 s); above, it keeps
    # oscillating (the Euler instability saturates where the friction slope flattens).
    ts = factor * standstill_sweep.ts_max
    r = rig.with_overrides({"timing.sample_time": ts, "timing.substeps": round(ts / 1e-4)})
    scen = sliding_scenario(ANGLE, 0.0, 1.0).with_overrides({"duration": 10.0, "eval_window": 2})
    run = ek.simulate(esmobc, scen, r)
    t, xh2 = run.time, run["xh2"]
    early = np.abs(xh2[(t >= 1) & (t < 2)]).max()
    late = np.abs(xh2[t >= 8]).max()
    if factor < 1:
        assert late < 0.1 * early
    else:
        assert late > 0.5 * early and late > 1e-3


@pytest.mark.parametrize("factor", [0.8, 1.2])
def test_sliding_ts_max_nonlinear_loop_decays_below_grows_above(esmobc, rig, factor):
    # Sliding at 1 rad/s the sampling limit is the hydraulic mode, Ts_max ≈ 1.34 ms. A
    # perturbation along the dominant mode decays at 0.8 Ts_max and grows at 1.2 Ts_max over
    # 200 samples. (Closer to Ts_max the margin is too thin to see within the ~0.25 rad the
    # actuator travels meanwhile, over which the chamber stiffness and the margin change.)
    ts_max = sample_time_sweep(esmobc, rig, ANGLE, 1.0, 1.0).ts_max
    assert 1.2e-3 < ts_max < 1.5e-3
    op = sliding_point(esmobc, rig, ANGLE, 1.0, 1.0, sample_time=factor * ts_max)
    growth, rho = dominant_growth(op, 200)
    assert (rho > 1.0) == (factor > 1.0)
    assert (growth > 1.0) == (factor > 1.0)


@pytest.mark.parametrize(("rate", "unstable"), [(0.164, True), (1.0, False)])
def test_unstable_sliding_is_the_stick_slip_of_the_simulation(esmobc, rig, rate, unstable):
    # The slow reference's top speed 0.164 rad/s lies on the Stribeck branch: steady sliding
    # is linearly unstable, and ehakit.simulate following a ramp at that speed stick-slips
    # (speed ripple > half the speed); at 1 rad/s it is stable and the ripple < 5 % of it.
    op = sliding_point(esmobc, rig, ANGLE, rate, 1.0)
    assert (op.linearize(split=False).loop_radius > 1.0) == unstable
    scen = sliding_scenario(ANGLE, rate, 1.0, t0=1.5).with_overrides(
        {"duration": 3.0, "eval_window": 1.0}
    )
    run = ek.simulate(esmobc, scen, rig)
    w = (run.time >= 1.0) & (run.time < 2.0)
    ripple = np.std(run["omega"][w] - run["ref_rate"][w]) / rate
    assert (ripple > 0.5) if unstable else (ripple < 0.05)


def test_baseline_loop_radius_leaves_out_the_monitoring_esmo(rig):
    # PID's ESMO only monitors: Φ is block-triangular, and the loop radius is the radius of
    # the plant + PID block alone.
    lin = sliding_point(ek.make_controller("pid"), rig, ANGLE, 0.0, 1.0).linearize()
    obs = [i for i, n in enumerate(lin.names) if n.startswith("xh")]
    rest = [i for i, n in enumerate(lin.names) if not n.startswith("xh")]
    assert np.abs(lin.Phi[np.ix_(rest, obs)]).max() == 0.0
    assert lin.loop_radius <= lin.spectral_radius


def test_stw_is_refused_with_a_reason(rig):
    with pytest.raises(ValueError, match="not differentiable"):
        sliding_point(ek.make_controller("stw"), rig, ANGLE, 0.0, 1.0)
