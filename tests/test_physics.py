"""The truth plant obeys the physics it claims: holding, load pressure, valves, design model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

import ehakit as ek
from core_helpers import integrate
from ehakit.model import f1, f2, g2, pack_model
from ehakit.plant import (
    FLOOR_BAND,
    OMEGA,
    P1,
    P2,
    THETA,
    bulk_modulus,
    initial_state,
    pack_plant,
    plant_rhs,
    valve_flows,
)

MODEL_FIELDS = ("Ja", "Da", "Ba", "Af", "tau1", "tau2", "Ct", "beta", "Dp", "V01", "V02")


def stribeck(plant: ek.PlantParams, w):
    """Sf(w) = tanh(tau1 w) - tanh(tau2 w), written out independently of the package."""
    return np.tanh(plant.tau1 * w) - np.tanh(plant.tau2 * w)


def closed_valve_leak(plant: ek.PlantParams, dp: float) -> float:
    """Flow through one closed valve (its leak area) at pressure drop ``dp`` [m³/s]."""
    k = plant.Cd * plant.leak_area * math.sqrt(2.0 / plant.rho)
    return k * dp / (dp * dp + plant.p_critical**2) ** 0.25


# --- pump stopped, valves shut -------------------------------------------------------------


@pytest.mark.parametrize("mass", [1.0, 21.0])
def test_stopped_pump_holds_the_load_exactly_when_all_leakage_is_behind_the_pocvs(mass):
    # pump_leak_share = 1: all of Ct is inside the pump, which V1/V2 cut off at n = 0;
    # leak_area = 0: the closed relief and make-up valves are perfectly tight.
    plant = ek.PlantParams(mass=mass, pump_leak_share=1.0, leak_area=0.0)
    x0 = initial_state(plant, math.radians(5))
    traj = integrate(plant, x0, 0.0, 2.0, every=100)
    # Nothing can move: the initial torque balance Da*(m g r/Da) - m g r is zero to one ulp,
    # so only rounding is allowed (1e-12 rad is ~3e-9 encoder counts).
    assert np.abs(traj[:, THETA] - x0[THETA]).max() <= 1e-12
    # 1e-6 Pa: rounding on MPa-level pressures (1e-12 relative).
    assert np.abs(traj[:, P1] - x0[P1]).max() <= 1e-6
    assert np.abs(traj[:, P2] - x0[P2]).max() <= 1e-6


@pytest.mark.parametrize("mass", [1.0, 21.0])
def test_stopped_pump_hold_drifts_no_faster_than_the_closed_valves_leak(mass):
    plant = ek.PlantParams(mass=mass, pump_leak_share=1.0)  # default leak_area 1e-12 m²
    x0 = initial_state(plant, math.radians(5))
    duration = 2.0
    traj = integrate(plant, x0, 0.0, duration, every=100)
    # Each chamber loses fluid through its closed relief and make-up valves (2 leak areas).
    q1 = 2 * closed_valve_leak(plant, x0[P1] - plant.p_tank)
    q2 = 2 * closed_valve_leak(plant, x0[P2] - plant.p_tank)
    # The load can sink at most as fast as the leaked volume allows: Da |omega| <= q1 + q2.
    assert np.abs(traj[:, OMEGA]).max() <= (q1 + q2) / plant.Da
    assert abs(traj[-1, THETA] - x0[THETA]) <= duration * (q1 + q2) / plant.Da
    # A chamber's pressure changes at most by beta/V times its own leak plus the displaced
    # flow (again at most q1 + q2); the bound is what 2 s of those flows can do.
    v1 = plant.V01 + plant.Da * x0[THETA]
    v2 = plant.V02 - plant.Da * x0[THETA]
    assert abs(traj[-1, P1] - x0[P1]) <= duration * plant.beta / v1 * (q1 + q1 + q2)
    assert abs(traj[-1, P2] - x0[P2]) <= duration * plant.beta / v2 * (q2 + q1 + q2)
    # ... and that is a hold: the encoder (20000 counts/rev) sees less than one count.
    assert abs(traj[-1, THETA] - x0[THETA]) < 2 * math.pi / 20000


@pytest.mark.parametrize("mass", [1.0, 21.0])
@pytest.mark.parametrize("share", [0.5, 0.0])
def test_stopped_pump_load_creeps_at_the_speed_actuator_leakage_allows(mass, share):
    # The actuator-side leakage Ca = Ct (1 - share) bypasses the closed POCVs, so the load
    # sinks until the leak Ca PL equals the displaced flow Da |omega| and the shaft torque
    # balances: Da PL = m g r - Ba |w| - Af Sf(|w|). Eliminating PL gives w*.
    plant = ek.PlantParams(mass=mass, pump_leak_share=share, leak_area=0.0)
    ca = plant.Ct * (1.0 - share)

    def residual(w):
        return (
            plant.Da**2 / ca * w
            + plant.Ba * w
            + plant.Af * stribeck(plant, w)
            - (plant.load_torque)
        )

    w_star = brentq(residual, 0.0, 10.0, xtol=1e-15)
    traj = integrate(plant, initial_state(plant, 0.5), 0.0, 1.0, every=100)
    # 1e-6 relative: the leakage transient (tau ~ 1/(Kb Ct) ~ 1 ms) and the mechanical one
    # (~0.1 s) have died out after 1 s; the observed deviation is below 1e-10.
    assert -traj[-1, OMEGA] == pytest.approx(w_star, rel=1e-6)
    pl = traj[-1, P1] - traj[-1, P2]
    assert ca * pl == pytest.approx(plant.Da * w_star, rel=1e-6)


# --- load pressure -------------------------------------------------------------------------


@pytest.mark.parametrize("mass", [1.0, 5.0, 21.0])
@pytest.mark.parametrize("air", [0.0, 0.002])
def test_held_load_pressure_equals_load_torque_over_displacement(mass, air):
    # Start with equal chamber pressures: the load must sink and compress chamber 1 until
    # it holds itself. No leakage path (share 1, tight valves), pump stopped.
    plant = ek.PlantParams(mass=mass, air_fraction=air, pump_leak_share=1.0, leak_area=0.0)
    x0 = np.array([0.1, 0.0, 2e6, 2e6, 0.0])
    traj = integrate(plant, x0, 0.0, 4.0, every=1000)
    end = traj[-1]
    # Settled: the slow mode is friction damping (Ba + Af (tau1 - tau2) ~ 960 N m s/rad)
    # against the oil spring Kb Da² (~6e3 N m/rad), tau ~ 0.15 s (longer with air); after
    # 4 s the speed is below 1e-9 rad/s and PL within 1e-6 of m g r / Da.
    assert abs(end[OMEGA]) < 1e-9
    assert end[P1] - end[P2] == pytest.approx(plant.load_torque / plant.Da, rel=1e-6)
    assert end[THETA] < x0[THETA]  # it got there by sinking


@pytest.mark.parametrize(
    ("mass", "n"), [(1.0, 500.0), (1.0, -500.0), (1.0, 1500.0), (21.0, 1500.0), (21.0, -1500.0)]
)
def test_steady_motion_balances_pump_flow_and_shaft_torque(mass, n):
    # A constant pump speed with the POCVs open drives the load to a steady speed where
    # Dp n = Ct PL + Da w (flow) and Da PL = m g r + Ba w + Af Sf(w) (torque).
    plant = ek.PlantParams(mass=mass, air_fraction=0.002, leak_area=0.0)
    x0 = initial_state(plant, 0.3)
    x0[4] = n
    traj = integrate(plant, x0, n, 0.5, every=100)
    _, w, p1, p2, _ = traj[-1]
    pl = p1 - p2
    # Speeds chosen outside the Stribeck hump's negative-slope band, so the steady state is
    # stable; 1e-9 relative: the transients (< 50 ms) are gone, observed residuals ~1e-13.
    assert abs(traj[-1, OMEGA] - traj[-2, OMEGA]) < 1e-9 * abs(w)
    assert plant.Dp * n == pytest.approx(plant.Ct * pl + plant.Da * w, rel=1e-9)
    torque = plant.load_torque + plant.Ba * w + plant.Af * stribeck(plant, w)
    assert plant.Da * pl == pytest.approx(torque, rel=1e-9)


# --- valves and the vapour floor -----------------------------------------------------------


@pytest.mark.parametrize("air", [0.0, 0.002])
@pytest.mark.parametrize("u", [2000.0, -2000.0])
def test_make_up_valve_feeds_the_sucked_chamber_and_keeps_it_off_the_floor(air, u):
    # A full-speed step from rest: the pump draws from one chamber faster than the
    # accelerating actuator refills it, so that chamber is sucked.
    plant = ek.PlantParams(mass=1.0, air_fraction=air)
    x0 = initial_state(plant, 1.0)
    x0[4] = u
    traj = integrate(plant, x0, u, 0.1)
    p = pack_plant(plant)
    flows = np.array([valve_flows(x, p) for x in traj])
    sucked = P2 if u > 0 else P1
    makeup = flows[:, 3] if u > 0 else flows[:, 2]  # Qv6 feeds chamber 2, Qv5 chamber 1
    # The make-up valve opened and fed the chamber: more than a closed valve's leak (1e-11).
    assert makeup.max() > 1e-7
    # ...and held it above the floor band, so the floor never had to act.
    assert traj[:, sucked].min() > plant.p_vapour + FLOOR_BAND
    assert traj[:, sucked].min() < plant.p_tank - plant.makeup_crack  # it really was sucked
    assert traj[:, [P1, P2]].min() >= plant.p_vapour


@pytest.mark.parametrize("air", [0.0, 0.002])
@pytest.mark.parametrize("u", [2000.0, -2000.0])
def test_vapour_floor_holds_without_make_up_valves(air, u):
    # No make-up valves at all (area 0, tight): only the cavitation floor (and, with air,
    # the air's softening at low pressure) stands between the sucked chamber and negative
    # pressure, at the engine's 100 us step.
    plant = ek.PlantParams(mass=1.0, air_fraction=air, makeup_area=0.0, leak_area=0.0)
    x0 = initial_state(plant, 1.0)
    x0[4] = u
    traj = integrate(plant, x0, u, 0.1)
    sucked = P2 if u > 0 else P1
    if air == 0.0:
        assert traj[:, sucked].min() < plant.p_vapour + FLOOR_BAND  # pure oil: on the floor
    else:
        assert traj[:, sucked].min() < 0.5 * plant.p_tank  # well below the tank: sucked
    assert traj[:, [P1, P2]].min() >= plant.p_vapour


@pytest.mark.parametrize("u", [2000.0, -2000.0])
def test_relief_valve_caps_the_pressure_the_pump_builds_against_a_heavy_inertia(u):
    # 250 kg m² of inertia (1000 kg on a 0.5 m pulley, no gravity) and little leakage: the
    # pump builds pressure far faster than the shaft accelerates, until V3/V4 open.
    plant = ek.PlantParams(mass=1000.0, pulley_radius=0.5, gravity=0.0, Ct=1e-13)
    x0 = initial_state(plant, 1.0)
    x0[4] = u
    traj = integrate(plant, x0, u, 0.3)
    p = pack_plant(plant)
    flows = np.array([valve_flows(x, p) for x in traj])
    loaded = P1 if u > 0 else P2
    relief = flows[:, 0] if u > 0 else flows[:, 1]
    assert traj[:, loaded].max() > plant.p_tank + plant.relief_setting  # the valve cracked
    assert relief.max() > 0.5 * plant.Dp * abs(u)  # and passes a real share of pump flow
    # Full-open V3/V4 pass more than the pump delivers, so the pressure stays within the
    # opening range above the setting.
    assert traj[:, loaded].max() <= plant.p_tank + plant.relief_setting + plant.relief_override


@pytest.mark.parametrize("air", [0.001, 0.002, 0.01])
def test_entrained_air_softens_the_oil_at_low_pressure_only(air):
    plant = ek.PlantParams(air_fraction=air)
    p = pack_plant(plant)
    # At tank pressure the mixture's compressibility is the volume-weighted sum of oil's
    # 1/beta and isothermal air's 1/p_tank.
    at_tank = 1.0 / ((1 - air) / plant.beta + air / plant.p_tank)
    assert bulk_modulus(plant.p_tank, p) == pytest.approx(at_tank, rel=1e-12)  # rounding
    pressures = np.geomspace(plant.p_tank, 1e9, 50)
    values = np.array([bulk_modulus(q, p) for q in pressures])
    assert np.all(np.diff(values) > 0)  # the air compresses away as pressure rises
    # At 1 GPa the air volume is 1e-4 of its tank value: within 1 % of the oil's beta.
    assert values[-1] == pytest.approx(plant.beta, rel=1e-2)
    assert bulk_modulus(plant.p_tank, pack_plant(ek.PlantParams())) == plant.beta  # no air


# --- the design model is the plant's reduced dynamics --------------------------------------


def _matched(mass: float) -> tuple[ek.PlantParams, ek.ModelParams]:
    """Plant with no air and tight valves, and the model with the same numbers.

    The model's Ja is the plant's total inertia (actuator plus m r² of the load).
    """
    plant = ek.PlantParams(mass=mass, air_fraction=0.0, leak_area=0.0, Ct=3e-12, Af=7.0)
    values = {k: getattr(plant, k) for k in MODEL_FIELDS}
    values["Ja"] = plant.inertia
    return plant, ek.ModelParams(**values)


def _random_states(rng, count, n_lo, n_hi):
    theta = rng.uniform(-1.5, 2.5, count)  # inside both chambers' range
    omega = rng.uniform(-3.0, 3.0, count)
    p1 = rng.uniform(0.5e6, 9e6, count)  # above the floor band, below the relief setting
    p2 = rng.uniform(0.5e6, 9e6, count)
    n = rng.uniform(n_lo, n_hi, count) * rng.choice([-1.0, 1.0], count)
    return np.column_stack([theta, omega, p1, p2, n])


@pytest.mark.parametrize("mass", [0.0, 1.0, 21.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_design_model_equals_truth_reduced_dynamics_when_parameters_match(mass, seed):
    plant, model = _matched(mass)
    p, m = pack_plant(plant), pack_model(model)
    rng = np.random.default_rng(seed)
    # |n| >= pocv_speed_open: V1/V2 fully open, so any pump_leak_share gives leakage Ct.
    states = _random_states(rng, 200, plant.pocv_speed_open, 3000.0)
    dx = np.empty(5)
    d1 = -plant.load_torque / plant.inertia  # the only term eq. (6) leaves to d1
    for x in states:
        u = x[4]  # ideal motor: the pump runs at the command
        plant_rhs(x, u, p, dx)
        th, w = x[THETA], x[OMEGA]
        x3 = plant.Da * (x[P1] - x[P2]) / plant.inertia
        dx3 = plant.Da * (dx[P1] - dx[P2]) / plant.inertia
        assert dx[THETA] == w
        # Rounding only: 1e-11 of the sum of the terms' magnitudes (dP1 and dP2 reach
        # 1e10 Pa/s and are subtracted, so a few 1e-16 relative are lost there).
        scale2 = abs(x3) + abs(f1(m, w)) + abs(d1)
        assert dx[OMEGA] == pytest.approx(x3 + f1(m, w) + d1, abs=1e-11 * scale2)
        terms3 = (f2(m, th, w, x3), g2(m, th) * u)
        assert dx3 == pytest.approx(sum(terms3), abs=1e-11 * sum(abs(t) for t in terms3))


def test_design_model_misses_the_pump_flow_the_half_open_pocvs_throttle():
    # Negative control for the test above: with |n| between the POCVs' crack and open
    # speeds the truth delivers only part of Dp n, and the model's g2 u no longer matches.
    plant, model = _matched(1.0)
    p, m = pack_plant(plant), pack_model(model)
    lo = plant.pocv_speed_crack + 0.2 * (plant.pocv_speed_open - plant.pocv_speed_crack)
    hi = plant.pocv_speed_crack + 0.8 * (plant.pocv_speed_open - plant.pocv_speed_crack)
    states = _random_states(np.random.default_rng(2), 50, lo, hi)
    states[:, P2] = states[:, P1]  # no load pressure, so the pump flow dominates d/dt x3
    states[:, OMEGA] = 0.0
    dx = np.empty(5)
    for x in states:
        plant_rhs(x, x[4], p, dx)
        dx3 = plant.Da * (dx[P1] - dx[P2]) / plant.inertia
        model_dx3 = f2(m, x[THETA], 0.0, 0.0) + g2(m, x[THETA]) * x[4]
        # The gate passes 10 %..90 % of the flow: off by more than 5 %.
        assert abs(dx3 - model_dx3) > 0.05 * abs(model_dx3)
