"""LESO math against pyadrc, and the ADRC and oracle controllers (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

import ehakit as ek
from ehakit.contrib import leso
from ehakit.model import chamber_stiffness, f1, pack_model


def test_discrete_gains_tend_to_the_bandwidth_gains():
    """L / Ts -> [4 wo, 6 wo², 4 wo³, wo⁴] as wo Ts -> 0, and the poles sit at exp(-wo Ts)."""
    wo = 300.0
    for n in (2, 3, 4):
        gains = np.array(leso.discrete_gains(n, wo, 1e-7)[:n])
        assert gains / 1e-7 == pytest.approx(leso.continuous_gains(n, wo), rel=1e-4)
        ts = 1e-3
        gains = np.array(leso.discrete_gains(n, wo, ts)[:n])
        ad = np.array([[ts ** (j - i) / math.factorial(j - i) if j >= i else 0.0
                        for j in range(n)] for i in range(n)])  # fmt: skip
        c = np.zeros((1, n))
        c[0, 0] = 1.0
        poles = np.linalg.eigvals((np.eye(n) - gains[:, None] @ c) @ ad)
        assert np.allclose(poles, np.exp(-wo * ts), atol=2e-4)  # an n-fold root


def test_leso_update_and_law_equal_pyadrc_for_a_second_order_plant():
    """pyadrc.StateSpace(order=2): 3 states, the case it covers. Same inputs, same z, same u."""
    pyadrc = pytest.importorskip("pyadrc")
    ts, b0, wc, k_eso = 1e-3, 67.0, 40.0, 8.0
    ref_ctrl = pyadrc.StateSpace(order=2, delta=ts, b0=b0, w_cl=wc, k_eso=k_eso)
    gains = leso.discrete_gains(3, k_eso * wc, ts)
    assert gains[:3] == pytest.approx(ref_ctrl.L.ravel(), rel=1e-13)
    rng = np.random.default_rng(3)
    ys = np.cumsum(rng.normal(0.0, 1e-3, 500)) + 0.3
    rs = 0.3 + 0.1 * np.sin(np.arange(500) * 0.01)
    z = np.zeros(3)
    u_prev = 0.0
    worst_z = worst_u = 0.0
    for y, r in zip(ys, rs, strict=True):
        u_ref = ref_ctrl(float(y), u_prev, float(r))
        leso.chain_predict(z, 3, b0, u_prev, ts)
        leso.correct(z, 3, gains, float(y))
        u = leso.law(z, 3, wc, b0, float(r), 0.0, 0.0, 0.0, np.inf)
        zr = ref_ctrl.eso_states.ravel()
        worst_z = max(worst_z, np.max(np.abs(z - zr) / (np.abs(zr) + 1e-9)))
        worst_u = max(worst_u, abs(u - u_ref) / (abs(u_ref) + 1e-9))
        u_prev = u_ref
    print(f"pyadrc cross-check: worst relative difference z {worst_z:.1e}, u {worst_u:.1e}")
    assert worst_z < 1e-9 and worst_u < 1e-9, (worst_z, worst_u)


def test_leso_estimates_a_constant_disturbance_on_a_chain():
    """y''' = b0 u + f with f constant: the 4-state LESO's f estimate converges to f."""
    ts, b0, f, wo = 1e-3, 67.0, -3.0e4, 400.0
    gains = leso.discrete_gains(4, wo, ts)
    x = np.zeros(4)  # true [y, y', y'', f] of the chain
    x[3] = f
    z = np.zeros(4)
    u = 0.0
    for k in range(200):
        u = 100.0 * np.sin(0.05 * k)
        leso.correct(z, 4, gains, x[0])
        leso.chain_predict(z, 4, b0, u, ts)
        leso.chain_predict(x, 4, b0, u, ts)
    leso.correct(z, 4, gains, x[0])
    assert z == pytest.approx(x, rel=1e-6)


# ----- the controllers, through the public interface -------------------------------------

SCENARIOS = ("slow-light", "slow-heavy", "fast-light")


def _rms(a):
    return float(np.sqrt(np.mean(np.square(a))))


def _window(run):
    return run.to_pandas().iloc[run.eval_start :]


@pytest.mark.parametrize(
    ("name", "rig", "me_bound"),
    [("adrc", "table1-low-leak", 0.5), ("adrc-model", "table1-low-leak", 1.0),
     ("adrc", "air-friction-rig", 2.0), ("adrc-model", "air-friction-rig", 0.5)],
)  # fmt: skip
def test_each_adrc_form_tracks_every_scenario(name, rig, me_bound):
    """No divergence, Me under the bound on all three scenarios. Measured (slow-light,
    slow-heavy, fast-light): default rig adrc 0.032 / 0.038 / 0.18°, adrc-model 0.47 /
    0.50 / 0.55° (its Table 1 model has 427x the rig's leakage); air-friction-rig adrc
    0.75 / 0.80 / 1.27°, adrc-model 0.091 / 0.098 / 0.122°."""
    ctrl = ek.make_controller(name)
    for scen in SCENARIOS:
        m = ek.simulate(ctrl, scen, rig).metrics()
        assert m["Me_deg"] < me_bound, (scen, m)


def test_model_assisted_eso_converges_on_a_matched_plant(matched_rig):
    """Table 1 as the truth, ideal encoder. The model-ESO's targets follow from the model:
    z2 = omega, z3 = x3 + d1 (the velocity channel's disturbance d1 lands in x3; the
    gravity load is one) and z4 = d2 + Kb Ct d1 + d1'. Over the evaluation window:
    velocity and z3 within 1 % RMS, z4 within 15 % RMS (measured 0.01-0.3 %, 0.8 / 0.1 /
    7.7 % on slow-light, slow-heavy, fast-light)."""
    model = ek.ModelParams()
    m = pack_model(model)
    for scen in SCENARIOS:
        run = ek.simulate(ek.make_controller("adrc-model"), scen, matched_rig)
        f = run.to_pandas()
        kb = np.array([chamber_stiffness(m, t) for t in f["theta"]])
        z4 = f["d2"] + kb * model.Ct * f["d1"] + np.gradient(f["d1"].to_numpy(), 1e-3)
        w = slice(run.eval_start, None)
        om, z3 = f["omega"].to_numpy()[w], (f["x3"] + f["d1"]).to_numpy()[w]
        assert _rms(f["xh2"].to_numpy()[w] - om) < 0.01 * _rms(om), scen
        assert _rms(f["xh3"].to_numpy()[w] - z3) < 0.01 * _rms(z3), scen
        assert _rms(f["xhe"].to_numpy()[w] - z4.to_numpy()[w]) < 0.15 * _rms(z4[w]), scen


def test_model_free_leso_converges_in_angle_and_velocity_and_needs_bandwidth_for_more(
    matched_rig,
):
    """The chain LESO on the matched plant: angle within 5e-5 rad RMS and velocity within
    15 % RMS on every scenario (measured 2.1e-5 rad; 12 / 13 / 2.8 %). Its acceleration
    estimate is not converged at omega_o = 400 rad/s (RMS error 1.8-2.4x the signal): the
    leakage pole at -761 1/s is inside f. Raising omega_o to 2000 rad/s (possible only
    with this ideal encoder) must cut that error by more than half."""
    m = pack_model(ek.ModelParams())

    def accel_error(run):
        f = _window(run)
        acc = f["d1"] + f["x3"] + np.array([f1(m, v) for v in f["omega"]])
        return _rms(f["xh3"] - acc) / _rms(acc)

    for scen in SCENARIOS:
        run = ek.simulate(ek.make_controller("adrc"), scen, matched_rig)
        f = _window(run)
        assert _rms(f["xh1"] - f["theta"]) < 5e-5, scen
        assert _rms(f["xh2"] - f["omega"]) < 0.15 * _rms(f["omega"]), scen
    fast = ek.make_controller("adrc", **{"observer.omega": 2000.0})
    run_400 = ek.simulate(ek.make_controller("adrc"), "fast-light", matched_rig)
    run_2000 = ek.simulate(fast, "fast-light", matched_rig)
    assert accel_error(run_2000) < 0.5 * accel_error(run_400)


def test_oracle_against_esmobc_on_a_matched_plant(matched_rig):
    """Does knowing the state help the ESMOBC law? It depends on the ESMO's discretisation.

    Measured Me [deg] (slow-light, slow-heavy, fast-light), Table 1 as truth, ideal encoder:
    oracle 0.061, 0.122, 0.134; ESMOBC with the 10-step ESMO (the earlier default) 0.129,
    0.137, 0.456: the oracle wins everywhere. ESMOBC with the default one-step ESMO 0.046,
    0.056, 0.098: it beats the oracle. The paper's gains (10 ms DSC filters) were set with
    the observer in the loop, and its injection v enters the law three times as extra fast
    feedback; the exact-state law lacks it. With 3 ms filters the oracle reaches 0.0076,
    0.063, 0.048: better than ESMOBC except on slow-heavy. So the yardstick for "what the
    observer costs" is the oracle with its own faster filters (docs/comparison.md).
    """
    oracle = ek.make_controller("oracle")
    fast_oracle = ek.make_controller("oracle", T1=0.003, T2=0.003)
    esmobc = ek.make_controller("esmobc")
    esmobc_10 = ek.make_controller("esmobc", **{"observer.substeps": 10})
    for scen in SCENARIOS:
        me = {name: ek.simulate(c, scen, matched_rig).metrics()["Me_deg"]
              for name, c in (("oracle", oracle), ("fast", fast_oracle), ("esmobc", esmobc),
                              ("esmobc10", esmobc_10))}  # fmt: skip
        assert me["oracle"] <= me["esmobc10"], (scen, me)
        assert me["esmobc"] < me["oracle"], (scen, me)
        if scen != "slow-heavy":
            assert me["fast"] < me["esmobc"], (scen, me)


def test_oracle_is_simulator_only_and_gives_no_number_without_truth():
    from ehakit.runtime import SimulatedHardware, run_loop

    oracle = ek.make_controller("oracle")
    rig = ek.load_rig("default-rig")
    hardware = SimulatedHardware(rig, theta0=0.1)
    with pytest.raises(ek.ParameterError, match=r"simulator-only.*ehakit\.simulate"):
        run_loop(oracle, hardware, ek.load_scenario("fast-light").reference, 1e-3, 10,
                 clock=lambda: 0.0, sleep=lambda s: None)  # fmt: skip
    assert type(oracle).simulator_only and not type(ek.make_controller("adrc")).simulator_only
    state = oracle.init(0.1)
    u, _ = oracle.update(state, 0.1, (0.1, 0.0, 0.0), 1e-3)  # as on a rig: truth is NaN
    assert np.isnan(u)
    truth = np.array([0.1, 0.0, 3e5, 3e5, 0.0])
    u, _ = oracle.update(state, 0.1, (0.1, 0.0, 0.0), 1e-3, truth=truth)
    assert np.isfinite(u)


def test_adrc_settings_are_validated_and_listed():
    with pytest.raises(ek.ParameterError, match="wc"):
        ek.make_controller("adrc", wc=-1.0)
    with pytest.raises(ek.ParameterError, match=r"observer\.omega"):
        ek.make_controller("adrc-model", **{"observer.omega": 0.0})
    from ehakit.control import controller_names

    assert {"adrc", "adrc-model", "oracle"} <= set(controller_names())
