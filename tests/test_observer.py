"""The ESMO: the paper's stability algebra, its boundary layer, and convergence on the rig."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_continuous_lyapunov

import ehakit as ek
from core_helpers import short
from ehakit.model import pack_model
from ehakit.observers.esmo import ESMO, propagate

# Theorem 1's reduced-order error matrix (equations.md §4).
A = np.array([[-3.0, 1.0, 0.0], [-3.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
W = 120.0  # the paper's observer bandwidth [rad/s]
L_CRIT = 9.0 * W / 8.0  # Routh-Hurwitz bound of s⁴ + L (s + w)³

# A model in which f1 and f2 vanish (no friction, no leakage, negligible Da²/Ja): the
# observer's error dynamics are then exactly the injection chain the paper analyses.
CHAIN_MODEL = ek.ModelParams(Ba=0.0, Af=0.0, Ct=0.0, Da=1e-9)


def test_paper_error_matrix_is_hurwitz_with_a_triple_pole_at_minus_one():
    assert np.linalg.eigvals(A).real.max() < 0
    # Bandwidth parameterisation: det(sI - A) = (s + 1)³. 1e-12: rounding of np.poly.
    np.testing.assert_allclose(np.poly(A), [1.0, 3.0, 3.0, 1.0], atol=1e-12)


@pytest.mark.parametrize(
    "q",
    [np.eye(3), np.diag([1.0, 10.0, 100.0]), "random"],
    ids=["identity", "diagonal", "random-spd"],
)
def test_lyapunov_equation_of_the_paper_matrix_gives_a_positive_definite_p(q):
    if isinstance(q, str):
        b = np.random.default_rng(3).normal(size=(3, 3))
        q = b @ b.T + 0.1 * np.eye(3)
    p = solve_continuous_lyapunov(A.T, -2.0 * q)  # A^T P + P A = -2 Q
    # 1e-10 relative to |Q|: the solver's rounding on a 3x3 system.
    np.testing.assert_allclose(A.T @ p + p @ A, -2.0 * q, atol=1e-10 * np.abs(q).max())
    np.testing.assert_allclose(p, p.T, atol=1e-12 * np.abs(p).max())
    assert np.linalg.eigvalsh((p + p.T) / 2).min() > 0


@pytest.mark.parametrize("ratio", [0.3, 0.6, 0.9, 0.99])
def test_boundary_layer_polynomial_is_unstable_below_nine_eighths_omega(ratio):
    gain = ratio * L_CRIT
    roots = np.roots(np.polyadd([1.0, 0, 0, 0, 0], gain * np.poly([-W, -W, -W])))
    assert roots.real.max() > 0


@pytest.mark.parametrize("ratio", [1.01, 1.1, 2.0, 10.0])
def test_boundary_layer_polynomial_is_stable_above_nine_eighths_omega(ratio):
    gain = ratio * L_CRIT
    roots = np.roots(np.polyadd([1.0, 0, 0, 0, 0], gain * np.poly([-W, -W, -W])))
    assert roots.real.max() < 0


def test_boundary_layer_polynomial_is_marginal_at_nine_eighths_omega():
    roots = np.roots(np.polyadd([1.0, 0, 0, 0, 0], L_CRIT * np.poly([-W, -W, -W])))
    # A pair on the imaginary axis: |Re| at rounding level (1e-9 of w).
    assert abs(roots.real.max()) < 1e-9 * W


def test_default_observer_gain_clears_the_boundary_layer_bound():
    obs = ESMO()
    assert obs.omega == W
    assert obs.eta / obs.eps > L_CRIT


def _linearised_error_matrix(obs: ESMO) -> np.ndarray:
    """Jacobian of the implemented ESMO's continuous dynamics at x^ = 0, y = 0, u = 0.

    One Euler substep of length h gives x^ + h F(x^); central differences of that map.
    """
    o = ESMO(omega=obs.omega, eta=obs.eta, eps=obs.eps, substeps=1).pack()
    m = pack_model(CHAIN_MODEL)
    h = 1e-9
    jac = np.zeros((4, 4))
    for j in range(4):
        d = 1e-6 * (obs.eps if j == 0 else 1.0)  # deep inside the tanh layer for x1
        plus, minus = np.zeros(4), np.zeros(4)
        plus[j], minus[j] = d, -d
        start_p, start_m = plus.copy(), minus.copy()
        propagate(o, m, plus, 0.0, 0.0, h)
        propagate(o, m, minus, 0.0, 0.0, h)
        jac[:, j] = ((plus - start_p) - (minus - start_m)) / (h * 2 * d)
    return jac


@pytest.mark.parametrize(
    ("eta", "eps", "omega"), [(2.0, 8e-3, 120.0), (2.0, 0.04, 120.0), (5.0, 1e-2, 60.0)]
)
def test_implemented_observer_linearises_to_the_boundary_layer_polynomial(eta, eps, omega):
    # Inside the boundary layer v = (eta/eps) x~1, and the code's error dynamics must have
    # characteristic polynomial s⁴ + L (s + w)³ with L = eta/eps.
    gain = eta / eps
    jac = _linearised_error_matrix(ESMO(eta=eta, eps=eps, omega=omega))
    expected = np.polyadd([1.0, 0, 0, 0, 0], gain * np.poly([-omega] * 3))
    # 1e-6 relative: finite differences (step 1e-6, map step 1e-9 s) keep ~8 digits; the
    # model's residual Kb Da²/Ja coupling is below 1e-12 of 3 w L.
    np.testing.assert_allclose(np.poly(jac), expected, rtol=1e-6)


@pytest.mark.parametrize(
    ("ratio", "grows"), [(0.6, True), (0.8, True), (1.3, False), (250.0 / L_CRIT, False)]
)
def test_observer_diverges_below_the_boundary_layer_bound_and_converges_above(ratio, grows):
    # The ESMO alone, fed a constant angle (the truth: at rest, so the true x2 = x3 = xe = 0)
    # and started with a 0.05 rad/s velocity error; 2 s at 1 kHz with 10 Euler steps per
    # sample, fine enough for the continuous-time bound to show (with one step the discrete
    # update moves it: ratio 1.3 grows; test_default_one_step_observer_converges_at_rest).
    obs = ESMO(eta=2.0, eps=2.0 / (ratio * L_CRIT), substeps=10)
    o, m = obs.pack(), pack_model(CHAIN_MODEL)
    xh = np.array([0.0, 0.05, 0.0, 0.0])
    speeds = []
    for _ in range(2000):
        propagate(o, m, xh, 0.0, 0.0, 1e-3)
        speeds.append(abs(xh[1]))
    tail = max(speeds[-200:])
    if grows:
        # Growth rate 11..22 1/s at these ratios: the error leaves the boundary layer, the
        # injection saturates and the integrator chain runs away (observed > 1e5 rad/s).
        assert tail > 100 * 0.05
    else:
        # Decay rate >= 17 1/s: after 2 s, e^-34 of the start is far below 1e-9 rad/s.
        assert tail < 1e-9


def test_default_one_step_observer_converges_at_rest():
    # The default ESMO (one Euler step per 1-ms sample, L = 250 1/s) on the same chain from a
    # 0.05 rad/s velocity error: the discrete update is stable, the error decays.
    obs = ESMO()
    assert obs.substeps == 1
    o, m = obs.pack(), pack_model(CHAIN_MODEL)
    xh = np.array([0.0, 0.05, 0.0, 0.0])
    for _ in range(2000):
        propagate(o, m, xh, 0.0, 0.0, 1e-3)
    assert abs(xh[1]) < 1e-9


def _replay_observer(obs: ESMO, model: ek.ModelParams, result, xh0: np.ndarray) -> np.ndarray:
    """Run the observer over a logged run's (y, u) from ``xh0``; row k = estimate at t_k."""
    o, m = obs.pack(), pack_model(model)
    ts = result.rig.timing.sample_time
    xh = xh0.astype(float).copy()
    rows = []
    for y, u in zip(result["y"], result["u"], strict=True):
        rows.append(xh.copy())
        propagate(o, m, xh, y, u, ts)
    return np.array(rows)


# Converged velocity error bound [rad/s] by ESMO Euler steps per sample. Ten steps: 0.01
# (see below). One step: near standstill f1's friction slope (-3840 1/s) makes the linearised
# step overshoot (1 - 3.84 < -1) until tanh(tau1 x^2) saturates, a bounded oscillation whose
# per-step change is at most Ts·Af·max(Sf)/Ja = 1e-3·10·0.9/0.25 = 0.036 rad/s: bound 0.04.
VELOCITY_RMS = {10: 0.01, 1: 0.04}


@pytest.mark.parametrize("substeps", [1, 10])
@pytest.mark.parametrize("controller", ["esmobc", "pidvff"])
@pytest.mark.parametrize("scenario", ["slow-light", "fast-light"])
def test_esmo_velocity_estimate_converges_to_true_velocity_on_the_matched_plant(
    controller, scenario, substeps, matched_rig
):
    # Table 1 is the truth (1 kg load: 1 % inertia mismatch), ideal encoder. The observer
    # is replayed over the run's measurements from a wrong start: 0.5 rad/s velocity error,
    # 50 rad/s² pressure-term error, 2 mrad angle error.
    ctrl = ek.make_controller(controller, **{"observer.substeps": substeps})
    run = ek.simulate(ctrl, short(scenario), matched_rig)
    start = np.array([run["y"][0] + 2e-3, 0.5, 50.0, 0.0])
    est = _replay_observer(ctrl.observer, ctrl.model, run, start)
    err = est[:, 1] - run["omega"]
    t = run.time
    assert abs(err[0]) > 0.4  # it did start wrong
    # Transient: the slowest boundary-layer pole decays at 51 1/s (L = 250, w = 120), so by
    # 0.1 s the 0.5 rad/s start is down e^-5; 0.05 rad/s leaves room for the ripple below
    # (observed 1e-3 .. 3e-2 rad/s between 0.05 and 0.1 s).
    assert np.abs(err[t >= 0.1]).max() < 0.05
    # Converged: 0.01 rad/s RMS (6 % of the slow reference's 0.16 rad/s peak rate, 1 % of
    # the fast one's 1.1 rad/s) with ten steps: observed 0.00015-0.0071 rad/s; the ESMOBC's
    # chattering command puts velocity ripple above the observer's bandwidth, hence its
    # larger value. One step: see VELOCITY_RMS (observed up to 0.016 rad/s, slow PIDVFF).
    assert np.sqrt(np.mean(err[t >= 0.2] ** 2)) < VELOCITY_RMS[substeps]


@pytest.mark.parametrize("substeps", [1, 10])
@pytest.mark.parametrize("scenario", ["slow-light", "fast-light"])
def test_esmo_pressure_estimate_tracks_x3_plus_the_mismatched_disturbance(
    scenario, substeps, matched_rig
):
    # The ESMO has no state for d1, so x^3 settles on x3 + d1 (equations.md §4), not x3.
    ctrl = ek.make_controller("esmobc", **{"observer.substeps": substeps})
    run = ek.simulate(ctrl, short(scenario), matched_rig)
    late = run.time >= 0.2
    target = (run["x3"] + run["d1"])[late]
    miss = run["xh3"][late] - target
    # Ten steps: 5 % RMS of the signal (observed 2-3 %: the ripple of the ESMOBC's command
    # again). One step: 10 % (observed 5.2 % slow-light, 2.0 % fast-light): the standstill
    # oscillation of x^2 (VELOCITY_RMS) enters x^3 through the 3 w v injection.
    share = {10: 0.05, 1: 0.10}[substeps]
    assert np.sqrt(np.mean(miss**2)) < share * np.sqrt(np.mean(target**2))
