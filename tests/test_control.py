"""Controllers: the typo in eq. (25) matters, anti-windup works, update is pure and exact."""

from __future__ import annotations

import math
import re

import numpy as np
import pytest

import ehakit as ek
from core_helpers import short
from ehakit.control import GAIN_UNITS
from ehakit.control.pid import INTEGRAL
from ehakit.control.stw import V
from ehakit.plant import N_STATE, driver_output, initial_state, pack_plant, rk4_step
from ehakit.sim.kernel import COL

CONTROLLER_NAMES = ["esmobc", "pid", "pidvff", "stw"]
TS = 1e-3


# --- eq. (25): the +alpha2f-dot term ------------------------------------------------------


@pytest.mark.parametrize("scenario", ["slow-light", "slow-heavy", "fast-light"])
def test_printed_law_without_alpha2f_dot_tracks_measurably_worse(scenario, default_rig):
    full = ek.simulate(ek.make_controller("esmobc"), short(scenario), default_rig).metrics()
    printed = ek.simulate(
        ek.make_controller("esmobc", printed_law=True), short(scenario), default_rig
    ).metrics()
    # On the default rig, 2 s runs, last 1 s: RMSE 0.07/0.07/0.33 deg with the term and
    # 1.69/1.99/1.86 deg without (x5.6 .. x29). A factor 3 on RMSE and on Me leaves room
    # for rig changes while still proving the term matters.
    assert printed["rmse_deg"] > 3 * full["rmse_deg"]
    assert printed["Me_deg"] > 3 * full["Me_deg"]
    assert printed["u_tv"] > full["u_tv"]  # and it chatters more


# --- anti-windup ------------------------------------------------------------------------


def _hold_error(controller: ek.Controller, error: float, samples: int):
    """Feed a constant tracking error (reference fixed, angle fixed) for ``samples`` steps."""
    state = controller.init(0.0)
    out = []
    for _ in range(samples):
        u, state = controller.update(state, 0.0, (error, 0.0, 0.0), TS)
        out.append(u)
    return np.array(out), state


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_pid_integrator_holds_while_the_output_is_saturated(sign):
    # Kp e = 2250 x 0.5 rad far above the 10 rad/s limit from the first sample on.
    u, state = _hold_error(ek.make_controller("pid", u_limit=10.0), sign * 0.5, 200)
    assert np.all(u == sign * 10.0)
    assert state.memory[INTEGRAL] == 0.0


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_pid_integrator_integrates_ki_e_dt_while_unsaturated(sign):
    e, n = sign * 0.5, 200
    _, state = _hold_error(ek.make_controller("pid", u_limit=1e9), e, n)
    # Forward-Euler sum of Ki e Ts over n samples; 1e-12 relative: rounding of the sum.
    assert state.memory[INTEGRAL] == pytest.approx(125.0 * e * TS * n, rel=1e-12)


def test_pid_integrator_unwinds_when_the_error_reverses_during_saturation():
    pid = ek.make_controller("pid", u_limit=10.0, Ki=1e4)
    state = pid.init(0.0)
    memory = state.memory.copy()
    memory[INTEGRAL] = 50.0  # wound up positive: the output is saturated high
    state = state._replace(memory=memory)
    # A small negative error: output Kp e + 50 still above +10, but the error now pulls back.
    u, after = pid.update(state, 0.0, (-1e-3, 0.0, 0.0), TS)
    assert u == 10.0
    assert after.memory[INTEGRAL] < 50.0


def test_stw_twisting_integral_is_clamped_to_the_output_limit():
    u, state = _hold_error(ek.make_controller("stw", u_limit=10.0), 0.5, 2000)
    # l2 Ts = 0.015 per sample would reach 30 rad/s after 2000 samples; the clamp holds 10.
    assert abs(state.memory[V]) == pytest.approx(10.0, rel=1e-12)  # rounding
    assert np.all(np.abs(u) <= 10.0)


def _step_response(controller: ek.Controller, plant: ek.PlantParams, target: float, seconds):
    """Closed loop in Python: rest at 5 deg, constant reference ``target`` [rad]."""
    p = pack_plant(plant)
    x = initial_state(plant, math.radians(5.0))
    work = [np.empty(N_STATE) for _ in range(5)]
    state = controller.init(x[0])
    angles = []
    for _ in range(round(seconds / TS)):
        u, state = controller.update(state, x[0], (target, 0.0, 0.0), TS)
        x[4] = driver_output(u, p)  # ideal motor
        angles.append(x[0])
        for _ in range(10):
            rk4_step(x, x[4], p, TS / 10, *work)
    return np.array(angles)


def test_pid_anti_windup_prevents_the_overshoot_of_a_wound_up_integrator():
    # A 30 deg step with the pump limited to 500 rad/s: the PID saturates for ~0.5 s. With
    # the limit known (anti-windup) it settles; with u_limit = 1e7 the controller never sees
    # saturation, its integrator winds up, and the angle overshoots. The gains are read in
    # deg-rad/s, because in rad-rad/s this PID stalls on friction 6 deg short of the target.
    plant = ek.PlantParams(pump_speed_max=500.0, air_fraction=0.002)
    target = math.radians(35.0)
    settings = {"gain_units": "deg-rad/s"}
    knows = _step_response(ek.make_controller("pid", u_limit=500.0, **settings), plant, target, 3)
    winds = _step_response(ek.make_controller("pid", u_limit=1e7, **settings), plant, target, 3)
    over_knows = math.degrees(knows.max() - target)
    over_winds = math.degrees(winds.max() - target)
    # Observed: 0.06 deg with anti-windup, 0.90 deg wound up (still 0.76 deg off at 3 s).
    assert over_winds > 0.5
    assert over_knows < 0.2 * over_winds
    assert abs(math.degrees(knows[-1] - target)) < 0.1  # settled within 0.1 deg
    assert abs(math.degrees(winds[-1] - target)) > 0.3  # still unwinding


# --- the controller contract: pure init/update, same numbers as the engine ---------------


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_controller_update_is_pure(name):
    ctrl = ek.make_controller(name)
    state = ctrl.init(0.1)
    for _ in range(5):  # move away from the all-zero start
        _, state = ctrl.update(state, 0.1, (0.12, 0.3, 0.0), TS)
    memory, estimate = state.memory.copy(), state.estimate.copy()
    u1, next1 = ctrl.update(state, 0.1003, (0.12, 0.3, 0.0), TS)
    np.testing.assert_array_equal(state.memory, memory)  # input state untouched
    np.testing.assert_array_equal(state.estimate, estimate)
    assert next1.memory is not state.memory and next1.estimate is not state.estimate
    u2, next2 = ctrl.update(state, 0.1003, (0.12, 0.3, 0.0), TS)
    assert u1 == u2  # same input, same output
    np.testing.assert_array_equal(next1.estimate, next2.estimate)
    assert not np.array_equal(next1.estimate, estimate)  # and it did advance the observer


@pytest.mark.parametrize("name", CONTROLLER_NAMES)
def test_controller_update_replays_the_engines_commands_and_estimates(name, default_rig):
    scenario = short("fast-light", duration=1.0, window=0.5)
    run = ek.simulate(ek.make_controller(name), scenario, default_rig)
    ctrl = run.controller  # the engine's copy, with the rig's pump limit filled in
    state = ctrl.init(run["y"][0])
    commands, estimates = [], []
    for t, y in zip(run.time, run["y"], strict=True):
        estimates.append(state.estimate.copy())  # the estimate the command at t is made from
        ref = tuple(float(v) for v in scenario.reference(t))
        u, state = ctrl.update(state, y, ref, default_rig.timing.sample_time)
        commands.append(u)
    # The same compiled sample function on the same inputs: identical up to rounding
    # (observed bit for bit); 1e-12 relative would still catch any change of the law.
    np.testing.assert_allclose(commands, run["u"], rtol=1e-12, atol=1e-9)
    # Row k of the log holds the estimate at t_k, the one u_k was computed from.
    np.testing.assert_allclose(
        np.array(estimates), run.log[:, [COL[c] for c in ("xh1", "xh2", "xh3", "xhe")]],
        rtol=1e-12, atol=1e-12,
    )  # fmt: skip


@pytest.mark.parametrize("units", sorted(GAIN_UNITS))
def test_baseline_gain_units_scale_error_in_and_command_out(units):
    # First sample of a P-only reading: derivative (no history) and integral are both 0.
    e_scale, u_scale = GAIN_UNITS[units]
    base = ek.make_controller("pid", u_limit=1e12)
    scaled = ek.make_controller("pid", u_limit=1e12, gain_units=units)
    u_base, _ = base.update(base.init(0.0), 0.0, (0.01, 0.0, 0.0), TS)
    u_scaled, _ = scaled.update(scaled.init(0.0), 0.0, (0.01, 0.0, 0.0), TS)
    assert u_base == pytest.approx(2.25e3 * 0.01, rel=1e-12)  # Kp e in rad -> rad/s
    assert u_scaled == pytest.approx(u_base * e_scale * u_scale, rel=1e-12)  # rounding


def test_unknown_controller_and_gain_reading_are_rejected_with_the_choices():
    with pytest.raises(ek.ParameterError, match="esmobc"):
        ek.make_controller("lqr")
    with pytest.raises(ek.ParameterError, match="deg-rpm"):
        ek.make_controller("pid", gain_units="furlongs")
    with pytest.raises(ek.ParameterError, match=re.escape("controller.k9")):
        ek.make_controller("esmobc", k9=1.0)
    with pytest.raises(ek.ParameterError, match=re.escape("observer.switching")):
        ek.make_controller("esmobc", **{"observer.switching": "relay"})
