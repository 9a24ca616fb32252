"""The Gymnasium environments: API conformance, reproduction of simulate, vector stepping."""

from __future__ import annotations

import importlib.util
import warnings
from pathlib import Path

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

import ehakit as ek  # noqa: E402
from ehakit.envs import ENV_ID, ControllerPolicy, EHAEnv, EHAVectorEnv  # noqa: E402
from ehakit.envs.episode import STUDY_LOAD, study_ranges  # noqa: E402

SHORT = ek.load_scenario("fast-light").with_overrides({"duration": 0.05, "eval_window": 0.02})


def test_check_env_passes_plain_and_with_estimates_and_randomisation():
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the ESMO estimates' unbounded box is intended
        check_env(gym.make(ENV_ID, scenario="fast-light", rig="default-rig").unwrapped)
        check_env(EHAEnv("slow-light", observe_estimates=True, randomize=True))


def test_pid_as_policy_reproduces_simulate_metrics():
    """Env metrics = simulate's to 1e-12 relative (only the action's rescaling rounds)."""
    path = Path(__file__).resolve().parents[1] / "examples" / "controller_as_policy.py"
    spec = importlib.util.spec_from_file_location("controller_as_policy", path)
    example = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(example)
    env_m, sim_m, total = example.run("pid", "fast-light", "default-rig")
    assert set(env_m) == set(ek.INDEXES)
    for key, value in sim_m.items():
        assert env_m[key] == pytest.approx(value, rel=1e-12, abs=1e-300), key
    assert total < 0


def test_reward_is_error_and_command_change_and_the_episode_is_the_scenario():
    env = EHAEnv(SHORT, du_weight=10.0)
    obs, info = env.reset(seed=0)
    n = SHORT.n_steps(env.ts)
    actions = np.linspace(0.0, 0.2, n)
    prev, steps = 0.0, 0
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(np.array([a], np.float32))
        a32 = float(np.float32(a))
        expected = -(np.degrees(abs(info["e1"])) + 10.0 * abs(a32 - prev))
        assert reward == pytest.approx(expected, rel=1e-12)
        assert obs[5] == a32 and obs[0] == pytest.approx(obs[1] - obs[2])
        prev, steps = a32, steps + 1
        if terminated or truncated:
            break
    assert truncated and not terminated and steps == n
    assert "metrics" in info
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1))


def test_seeded_resets_draw_the_study_ranges_reproducibly():
    env = EHAEnv(SHORT, randomize=True)
    rig = ek.load_rig("default-rig")
    ranges = study_ranges(rig)
    assert ranges["scenario.load_mass"] == STUDY_LOAD
    assert ranges["plant.Af"] == pytest.approx((0.8 * rig.plant.Af, 1.2 * rig.plant.Af))
    draws = [env.reset(seed=s)[1]["params"] for s in (1, 2, 1)]
    assert draws[0] == draws[2] and draws[0] != draws[1]
    for params in draws:
        assert set(params) == set(ranges)
        for key, value in params.items():
            assert ranges[key][0] <= value <= ranges[key][1]
    # the drawn plant is the one stepped: a heavier load needs more holding pressure
    light = EHAEnv(SHORT, randomize={"scenario.load_mass": (1.0, 1.0)})
    heavy = EHAEnv(SHORT, randomize={"scenario.load_mass": (21.0, 21.0)})
    assert light.reset(seed=0)[1]["params"] == {"scenario.load_mass": 1.0}
    assert heavy.reset(seed=0)[1]["params"] == {"scenario.load_mass": 21.0}
    assert heavy.episode.x0[2] > light.episode.x0[2]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"randomize": {"plant.mass": (1, 2)}}, "unknown key 'plant.mass'"),
        ({"randomize": {"plant.Af": (5, 1)}}, "low <= high"),
        ({"randomize": {"plant.Af": (-5, 1)}}, "plant.Af"),
        ({"randomize": {"plant.Af": "wide"}}, "pair of numbers"),
        ({"randomize": "yes"}, "randomize"),
        ({"du_weight": -1.0}, "env.du_weight"),
        ({"scenario": "no-such"}, "unknown scenario"),
    ],
)
def test_bad_settings_are_refused_naming_the_field(kwargs, match):
    with pytest.raises(ek.ParameterError, match=match):
        EHAEnv(**{"scenario": SHORT, **kwargs})


def test_bad_actions_and_options():
    env = EHAEnv(SHORT)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(1))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.array([np.nan]))
    _, _, _, _, info = env.step(np.array([7.0]))  # clipped to the pump limit
    assert info["u"] == env.rig.plant.pump_speed_max
    with pytest.raises(ek.ParameterError, match="noise_seed"):
        env.reset(options={"bogus": 1})


def test_breaking_the_plant_terminates_with_the_remaining_samples_charged():
    scen = SHORT.with_overrides({"duration": 3.0, "eval_window": 1.0})
    env = EHAEnv(scen, divergence_error_deg=180.0)
    env.reset(seed=0)
    n = scen.n_steps(env.ts)
    steps = 0
    while True:
        obs, reward, terminated, truncated, info = env.step(np.array([1.0]))
        steps += 1
        if terminated or truncated:
            break
    assert terminated and not truncated, "full pump speed for 3 s should break the actuator"
    assert "mechanical range" in info["diverged"]
    assert info["diverge_time"] == pytest.approx(steps * env.ts)
    assert reward <= -180.0 * (n - steps + 1)
    assert np.isfinite(obs).all() and env.observation_space.contains(obs)


def test_vector_env_steps_like_single_envs_and_autoresets():
    envs = gym.make_vec(ENV_ID, num_envs=3, vectorization_mode="vector_entry_point",
                        scenario=SHORT, rig="table1-low-leak")  # fmt: skip
    assert isinstance(envs, EHAVectorEnv)
    single = EHAEnv(SHORT, rig="table1-low-leak")  # a noise-free rig
    obs_v, _ = envs.reset(seed=5)
    obs_s, _ = single.reset(seed=5)
    assert np.array_equal(obs_v[1], obs_s)  # no randomisation, no noise: same start
    rng = np.random.default_rng(0)
    n = SHORT.n_steps(single.ts)
    for k in range(n):
        acts = rng.uniform(-0.1, 0.1, (3, 1)).astype(np.float32)
        obs_v, r_v, term_v, trunc_v, _ = envs.step(acts)
        obs_s, r_s, _, trunc_s, _ = single.step(acts[1])
        assert np.array_equal(obs_v[1], obs_s) and r_v[1] == r_s, k
    assert trunc_v.all() and trunc_s and not term_v.any()
    obs_v, r_v, term_v, trunc_v, _ = envs.step(np.ones((3, 1), np.float32))  # autoreset step
    assert np.array_equal(obs_v[1], single.reset(seed=5)[0]) and (r_v == 0).all()
    assert not (term_v.any() or trunc_v.any())
    with pytest.raises(ek.ParameterError, match="num_envs"):
        EHAVectorEnv(num_envs=0)


def test_controller_policy_fills_in_the_pump_limit():
    env = EHAEnv(SHORT)
    policy = ControllerPolicy.for_env(ek.make_controller("pid"), env)
    assert policy.controller.u_limit == env.rig.plant.pump_speed_max
    obs, _ = env.reset(seed=0)
    assert env.action_space.contains(policy(obs).astype(np.float32))


def test_observed_esmo_estimates_are_the_ones_simulate_logs():
    """With observe_estimates, obs[6:9] at sample k = simulate's xh2, xh3, xhe at row k."""
    scen = ek.load_scenario("fast-light").with_overrides({"duration": 1.0, "eval_window": 0.5})
    env = EHAEnv(scen, observe_estimates=True)
    policy = ControllerPolicy.for_env(ek.make_controller("pid"), env)
    obs, _ = env.reset(seed=0, options={"noise_seed": 0})
    policy.reset(obs)
    rows = [obs[6:9].copy()]
    done = False
    while not done:
        obs, _, terminated, truncated, _ = env.step(policy(obs))
        rows.append(obs[6:9].copy())
        done = terminated or truncated
    log = ek.simulate(policy.controller, scen, "default-rig", seed=0).to_pandas()
    expected = log[["xh2", "xh3", "xhe"]].to_numpy()
    got = np.array(rows[: len(expected)])
    assert np.allclose(got, expected, rtol=1e-9, atol=1e-9 * np.abs(expected).max(axis=0))


@pytest.mark.parametrize(
    "overrides",
    [{"sensor.delay_samples": 2}, {"plant.motor_time_constant": 0.002}, {"sensor.noise_std": 2e-5}],
)
def test_policy_reproduces_simulate_with_delay_motor_lag_and_noise(overrides):
    """The delay line, the motor-lag branch and the noise stream follow simulate too."""
    rig = ek.load_rig("default-rig").with_overrides(overrides)
    scen = ek.load_scenario("fast-light").with_overrides({"duration": 2.0, "eval_window": 1.0})
    env = EHAEnv(scen, rig)
    policy = ControllerPolicy.for_env(ek.make_controller("pidvff"), env)
    obs, _ = env.reset(seed=0, options={"noise_seed": 7})
    policy.reset(obs)
    done = False
    while not done:
        obs, _, terminated, truncated, info = env.step(policy(obs))
        done = terminated or truncated
    assert truncated
    sim = ek.simulate(policy.controller, scen, rig, seed=7).metrics()
    for key, value in sim.items():
        assert info["metrics"][key] == pytest.approx(value, rel=1e-12, abs=1e-300), key
