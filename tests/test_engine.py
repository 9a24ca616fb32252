"""The sampled-data engine: RK4's order, agreement with Radau, failures, and the no-JIT path."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import ehakit as ek
from core_helpers import integrate, short
from ehakit.plant import (
    FLOOR_BAND,
    N_STATE,
    P1,
    P2,
    PUMP,
    THETA,
    pack_plant,
    plant_rhs,
    rk4_step,
)
from ehakit.sim.run import prepare

STATE_NAMES = ("theta", "omega", "P1", "P2", "pump_speed")
# Error scale per state component: 1 rad, 1 rad/s, 1 MPa, 1 MPa, 1000 rad/s.
SCALE = np.array([1.0, 1.0, 1e6, 1e6, 1e3])


def _rhs(plant_vec, u):
    def f(_t, x):
        dx = np.empty(N_STATE)
        plant_rhs(x, u, plant_vec, dx)
        return dx

    return f


# --- RK4 -----------------------------------------------------------------------------------

SMOOTH_CASES = {
    # mass [kg], air fraction, motor lag [s], start angle [rad], start pump speed, command
    "light-lifting": (5.0, 0.005, 0.01, 0.2, 300.0, 800.0),
    "heavy-lifting": (21.0, 0.005, 0.01, 0.5, 400.0, 1500.0),
}


@pytest.mark.parametrize("case", sorted(SMOOTH_CASES))
def test_rk4_converges_at_fourth_order_on_a_smooth_case(case):
    mass, air, taum, theta0, n0, u = SMOOTH_CASES[case]
    plant = ek.PlantParams(mass=mass, air_fraction=air, motor_time_constant=taum)
    p = pack_plant(plant)
    x0 = np.array([theta0, 0.0, 0.0, 0.0, n0])
    x0[P1] = plant.p_low_initial + max(plant.load_torque / plant.Da, 0.0)
    x0[P2] = plant.p_low_initial
    duration = 0.08
    ref = solve_ivp(
        _rhs(p, u), (0.0, duration), x0, method="DOP853", rtol=1e-13, atol=1e-15 * SCALE,
        dense_output=True,
    )  # fmt: skip
    loose = solve_ivp(
        _rhs(p, u), (0.0, duration), x0, method="DOP853", rtol=1e-12, atol=1e-14 * SCALE
    )
    assert ref.success and loose.success
    # The case really is smooth: n is a state and the POCVs stay fully open, no valve
    # reaches its cracking pressure, no chamber nears the floor (all are C¹ switches).
    path = ref.sol(np.linspace(0.0, duration, 801))
    assert np.abs(path[PUMP]).min() > plant.pocv_speed_open
    for chamber in (path[P1], path[P2]):
        assert (plant.p_tank - chamber).max() < plant.makeup_crack
        assert (chamber - plant.p_tank).max() < plant.relief_setting
        assert chamber.min() > plant.p_vapour + FLOOR_BAND
    steps = [8e-4, 4e-4, 2e-4, 1e-4]
    errors = []
    for h in steps:
        end = integrate(plant, x0, u, duration, h=h, every=round(duration / h))[-1]
        errors.append(np.max(np.abs(end - ref.y[:, -1]) / SCALE))
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    # Classical RK4: global error ~ h⁴ (observed fitted slopes 3.97 and 4.08).
    assert slope == pytest.approx(4.0, abs=0.3)
    # The fit sees truncation error only: even the finest step's error (~1e-10 of SCALE) is
    # 10x what separates the reference from a 10x looser solve of the same problem (an
    # upper estimate of that looser solve's error, so of the reference's too).
    assert errors[-1] > 10 * np.max(np.abs(loose.y[:, -1] - ref.y[:, -1]) / SCALE)


# --- agreement with an implicit, tight solver ----------------------------------------------


def test_fixed_step_plant_matches_radau_on_the_logged_input_sequence(default_rig):
    scenario = short("fast-light", duration=0.3, window=0.1)
    controller = ek.make_controller("esmobc")
    run = ek.simulate(controller, scenario, default_rig)
    packed = prepare(controller, scenario, default_rig)
    p, ts, sub = packed.plant, packed.sample_time, packed.substeps
    ideal_motor = default_rig.plant.motor_time_constant == 0.0
    u_seq = run["u_drive"]
    work = [np.empty(N_STATE) for _ in range(5)]

    def replay(substeps):
        x, rows = packed.x0.copy(), []
        for u in u_seq:
            if ideal_motor:
                x[PUMP] = u
            rows.append(x.copy())
            for _ in range(substeps):
                rk4_step(x, u, p, ts / substeps, *work)
        return np.array(rows)

    engine = np.column_stack([run[c] for c in ("theta", "omega", "p1", "p2")])
    fixed = replay(sub)
    # Sanity: replaying the held commands with rk4_step is what the engine did (rounding).
    np.testing.assert_allclose(fixed[:, :4], engine, rtol=1e-13, atol=1e-13)
    halved = replay(2 * sub)
    x, radau = packed.x0.copy(), []
    for u in u_seq:
        if ideal_motor:
            x[PUMP] = u
        radau.append(x.copy())
        sol = solve_ivp(
            _rhs(p, u), (0.0, ts), x, method="Radau", rtol=1e-10,
            atol=np.array([1e-12, 1e-10, 1e-3, 1e-3, 1e-9]),
        )  # fmt: skip
        assert sol.success
        x = sol.y[:, -1].copy()
    radau = np.array(radau)
    # Allowed error: twice the engine's own RK4 error, estimated by Richardson from the
    # step-halved replay (16/15 |x_h - x_h/2| is asymptotically exact for a 4th-order
    # method), plus what Radau's tolerances can accumulate over 300 samples.
    for j, radau_tol in ((THETA, 1e-9), (P1, 1.0), (P2, 1.0)):
        richardson = 16.0 / 15.0 * np.abs(fixed[:, j] - halved[:, j]).max()
        error = np.abs(engine[:, j] - radau[:, j]).max()
        assert error <= 2.0 * richardson + radau_tol, STATE_NAMES[j]
    # Observed: ~1e-8 rad. That is what matters for the loop: 1e-3 of one
    # encoder count (3.1e-4 rad), so integration error never shows in a measurement.
    assert np.abs(engine[:, THETA] - radau[:, THETA]).max() < 1e-3 * 2 * math.pi / 20000


# --- failures are errors with a time and a state, never NaN in a result --------------------


def _assert_names_time_and_state(err: ek.SimulationError, duration: float):
    assert 0.0 < err.time <= duration
    text = str(err)
    assert f"t = {err.time:.4f} s" in text
    for name in STATE_NAMES:
        assert f"{name}=" in text
    assert err.state.shape == (N_STATE,)
    assert err.reason in text


def test_running_past_the_chamber_end_stops_with_the_time_and_state(default_rig):
    # 150 deg amplitude from 5 deg up: the reference passes the end of chamber 2
    # (98 % of V02/Da = 218 deg) at t = 1.60 s.
    scenario = short(
        "slow-light",
        duration=3.0,
        **{"reference.amplitude_deg": 150.0, "reference.offset_deg": 155.0},
        **{"reference.frequency_hz": 0.2},
    )
    plant = default_rig.plant
    limit = 0.98 * plant.V02 / plant.Da
    t = np.arange(0.0, 3.0, 1e-4)
    crossing = t[np.argmax(scenario.reference(t)[0] > limit)]
    with pytest.raises(ek.SimulationError) as info:
        ek.simulate(ek.make_controller("esmobc"), scenario, default_rig)
    err = info.value
    _assert_names_time_and_state(err, scenario.duration)
    assert "mechanical range" in err.reason
    # The ESMOBC tracks within a degree, so it fails within 50 ms of the reference's
    # crossing (observed +11 ms), with the angle at the limit.
    assert abs(err.time - crossing) < 0.05
    assert err.state[THETA] >= limit
    # Cut before the crossing, the same run completes and is finite throughout.
    early_scenario = scenario.with_overrides({"duration": 1.5})
    early = ek.simulate(ek.make_controller("esmobc"), early_scenario, default_rig)
    assert np.isfinite(early.log).all()


def test_an_unstable_integration_stops_mid_run_with_the_time_and_state(default_rig):
    # One RK4 step per 50 ms sample: the friction mode near zero speed (~4e3 1/s) makes
    # h·lambda ~ 200, far outside RK4's stability region; the run blows up after a while.
    # ek.simulate refuses it up front (ehakit.sim.preflight); the engine itself stops it.
    from ehakit.sim.preflight import PreflightError
    from ehakit.sim.run import execute, prepare

    rig = default_rig.with_overrides({"timing.sample_time": 0.05, "timing.substeps": 1})
    scenario = short("slow-light", duration=2.0)
    with pytest.raises(PreflightError, match="substeps"):
        ek.simulate(ek.make_controller("pid"), scenario, rig)
    with pytest.raises(ek.SimulationError) as info:
        execute(prepare(ek.make_controller("pid"), scenario, rig))
    _assert_names_time_and_state(info.value, scenario.duration)
    assert info.value.time > 0.05  # mid-run, not at the first sample


def _run_script(code: str, disable_jit: bool = True) -> dict:
    env = dict(os.environ)
    if disable_jit:
        env["NUMBA_DISABLE_JIT"] = "1"
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
        check=False,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


NAN_SCRIPT = """
import json, math
import numpy as np
import ehakit as ek
import ehakit.plant as plant
import ehakit.sim.kernel as kernel

assert not hasattr(kernel.closed_loop, "py_func"), "JIT is on"
scenario = ek.load_scenario("fast-light").with_overrides({"duration": 0.3, "eval_window": 0.1})
controller = ek.make_controller("esmobc")
clean = ek.simulate(controller, scenario, "air-friction-rig")
threshold = 0.095  # rad: the angle passes it at about t = 0.08 s
nan = float("nan")
if hasattr(plant, "rhs"):  # the scalar right-hand side every integrator step calls
    original = plant.rhs

    def poisoned(theta, *rest):
        out = original(theta, *rest)
        return tuple(nan for _ in out) if theta > threshold else out

    plant.rhs = poisoned
else:
    original = plant.plant_rhs

    def poisoned(x, u, p, dx):
        original(x, u, p, dx)
        if x[0] > threshold:
            dx[:] = nan

    plant.plant_rhs = poisoned
try:
    ek.simulate(controller, scenario, "air-friction-rig")
    print(json.dumps({"raised": False}))
except ek.SimulationError as err:
    crossing = float(clean.time[np.argmax(clean["theta"] > threshold)])
    print(json.dumps({
        "raised": True, "message": str(err), "time": err.time, "reason": err.reason,
        "state": [float(v) for v in err.state], "crossing": crossing,
        "ts": 1e-3,
    }))
"""


def test_a_right_hand_side_that_turns_nan_mid_run_raises_with_time_and_state():
    # Pure-Python engine (NUMBA_DISABLE_JIT) with the plant's right-hand side patched to
    # return NaN once the angle passes a threshold mid-run.
    out = _run_script(NAN_SCRIPT)
    assert out["raised"], "simulate returned a result from a NaN plant"
    assert "NaN or infinite" in out["reason"]
    assert f"t = {out['time']:.4f} s" in out["message"]
    assert "theta=nan" in out["message"]
    assert all(math.isnan(v) for v in out["state"])  # and the error carries that state
    # It stops in the sample where the threshold is crossed: the state is NaN at that
    # sample's end, or one sample earlier if an RK4 stage overshot the threshold.
    assert out["time"] == pytest.approx(out["crossing"], abs=out["ts"] * 1.001)
    assert 0.05 < out["time"] < 0.3


NOJIT_SCRIPT = """
import json
import numpy as np
import ehakit as ek
import ehakit.sim.kernel as kernel

assert not hasattr(kernel.closed_loop, "py_func"), "JIT is on"
scenario = ek.load_scenario("fast-light").with_overrides({"duration": 0.3, "eval_window": 0.1})
out = {}
for name in ("esmobc", "pid", "stw"):
    run = ek.simulate(ek.make_controller(name), scenario, "air-friction-rig")
    out[name] = {"metrics": run.metrics(), "log": run.log.tolist()}
print(json.dumps(out))
"""


def test_numba_disabled_engine_runs_and_matches_the_compiled_one(default_rig):
    pure = _run_script(NOJIT_SCRIPT)
    scenario = short("fast-light", duration=0.3, window=0.1)
    for name, got in pure.items():
        run = ek.simulate(ek.make_controller(name), scenario, default_rig)
        # Same arithmetic in both (no libm-dependent calls differ): observed bit for bit;
        # 1e-10 relative allows for a libm ulp amplified over 300 samples of closed loop.
        np.testing.assert_allclose(np.array(got["log"]), run.log, rtol=1e-10, atol=1e-12)
        for key, value in run.metrics().items():
            assert got["metrics"][key] == pytest.approx(value, rel=1e-10, abs=1e-12), key


# --- every shipped combination produces a finite result -------------------------------------


@pytest.mark.parametrize("name", ["esmobc", "pid", "pidvff", "stw"])
@pytest.mark.parametrize("scenario", ["slow-light", "slow-heavy", "fast-light"])
def test_shipped_runs_give_finite_logs_and_indexes(name, scenario, default_rig):
    run = ek.simulate(ek.make_controller(name), short(scenario), default_rig)
    assert np.isfinite(run.log).all()
    metrics = run.metrics()
    assert all(math.isfinite(v) for v in metrics.values())
    assert run.log.shape[0] == round(2.0 / default_rig.timing.sample_time)
    if name == "esmobc":
        # The default rig's pump limits are meant not to bind for the paper's controller.
        assert metrics["sat_frac"] == 0.0
    # Engine bookkeeping: the evaluation window is the scenario's last second.
    assert run.eval_start == run.log.shape[0] - 1000
    np.testing.assert_allclose(np.diff(run.time), default_rig.timing.sample_time, rtol=1e-9)
