"""The indexes of equations.md §7 on signals whose values are known in closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

import ehakit as ek
from core_helpers import short
from ehakit.metrics import INDEXES, all_indexes, effort_indexes, oscillation, tracking_indexes


def sine_error(amplitude_deg: float, periods: int, samples_per_period: int = 4000):
    """e1 = A sin(2 pi t) over whole periods [rad]; the peaks fall on samples."""
    k = np.arange(periods * samples_per_period)
    return np.radians(amplitude_deg) * np.sin(2 * np.pi * k / samples_per_period)


@pytest.mark.parametrize("amplitude", [0.1, 1.6129, 30.0])
@pytest.mark.parametrize("periods", [1, 3])
def test_indexes_of_a_sine_error_match_the_closed_forms(amplitude, periods):
    got = tracking_indexes(sine_error(amplitude, periods))
    # Exact for uniform samples over whole periods: max |sin| = 1 is sampled, and
    # mean(sin²) = 1/2. Tolerance: rad -> deg rounding (1e-12 relative).
    assert got["Me_deg"] == pytest.approx(amplitude, rel=1e-12)
    assert got["rmse_deg"] == pytest.approx(amplitude / math.sqrt(2), rel=1e-12)
    # mean |sin| over N samples is 2/pi up to O(1/N²) (N = 4000: ~2e-7 relative).
    mu = 2 * amplitude / math.pi
    assert got["mu_deg"] == pytest.approx(mu, rel=1e-6)
    # sigma is the spread of |e1|: sqrt(mean sin² - mu²) = A sqrt(1/2 - 4/pi²); same O(1/N²),
    # amplified by the subtraction (1/2 - 4/pi² ~ 0.095), hence 1e-5.
    assert got["sigma_deg"] == pytest.approx(amplitude * math.sqrt(0.5 - 4 / math.pi**2), rel=1e-5)


@pytest.mark.parametrize("value_deg", [-0.5, 0.0, 2.0])
def test_indexes_of_a_constant_error(value_deg):
    got = tracking_indexes(np.full(500, math.radians(value_deg)))
    a = abs(value_deg)
    assert got["Me_deg"] == pytest.approx(a, rel=1e-12, abs=1e-15)  # rounding
    assert got["mu_deg"] == pytest.approx(a, rel=1e-12, abs=1e-15)
    assert got["rmse_deg"] == pytest.approx(a, rel=1e-12, abs=1e-15)
    assert got["sigma_deg"] == pytest.approx(0.0, abs=1e-12)  # |e1| never varies


def test_tracking_indexes_are_even_in_the_error():
    e = sine_error(1.0, 1) + np.radians(0.3)  # offset, so e and -e are different signals
    a, b = tracking_indexes(e), tracking_indexes(-e)
    for key in ("Me_deg", "mu_deg", "sigma_deg", "rmse_deg"):
        assert a[key] == pytest.approx(b[key], rel=1e-12)  # all are functions of |e|


def test_indexes_are_in_degrees_for_errors_in_radians():
    assert tracking_indexes(np.array([math.pi, -math.pi]))["Me_deg"] == pytest.approx(180.0)


def test_effort_indexes_of_a_square_wave_command():
    a, n = 7.0, 101
    u = a * np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    u[:10] = 0.0  # ten samples with the command (and so the drive) off the limit
    drive = np.clip(u, -5.0, 5.0)
    got = effort_indexes(u, drive, 5.0)
    assert got["u_max"] == a
    steps = np.abs(np.diff(u)).sum()  # 2a per step after the first ten, a at the tenth
    assert got["u_tv"] == pytest.approx(steps, rel=1e-12)
    assert steps == pytest.approx((n - 11) * 2 * a + a, rel=1e-12)
    assert got["sat_frac"] == pytest.approx((n - 10) / n, rel=1e-12)


def test_a_two_dimensional_batch_reduces_per_row():
    rng = np.random.default_rng(7)
    e = np.vstack([sine_error(2.0, 1), np.full(4000, 0.01), rng.normal(0, 0.01, 4000)])
    u = rng.normal(0, 100, e.shape)
    drive = np.clip(u, -150, 150)
    batch = all_indexes(e, u, drive, 150.0)
    assert set(batch) == set(INDEXES)
    for i in range(e.shape[0]):
        row = all_indexes(e[i], u[i], drive[i], 150.0)
        for key in INDEXES:
            assert batch[key].shape == (3,)
            # Same numbers, same order of summation per row: rounding only.
            assert batch[key][i] == pytest.approx(row[key], rel=1e-12, abs=1e-15), key


def test_run_result_metrics_are_the_indexes_of_its_evaluation_window(default_rig):
    run = ek.simulate(ek.make_controller("pid"), short("fast-light", 2.0, 0.5), default_rig)
    window = run.time >= 1.5 - 1e-9  # the last 0.5 s = 500 samples
    assert window.sum() == 500
    e = run["theta"][window] - run["ref"][window]
    expected = all_indexes(e, run["u"][window], run["u_drive"][window], run.u_limit)
    got = run.metrics()
    for key in INDEXES:
        assert got[key] == pytest.approx(float(expected[key]), rel=1e-12, abs=1e-15), key
    # The window matters: the whole run (with the start-up transient) gives another mean.
    assert tracking_indexes(run.error)["mu_deg"] != pytest.approx(got["mu_deg"], rel=1e-6)


def test_a_pinned_command_counts_as_saturated_even_behind_a_driver_deadband():
    # The command sits at the limit; the driver subtracts a 15 rad/s deadband, so its
    # output never reaches the limit. Half the samples are pinned.
    u = np.array([200.0, 200.0, 50.0, -10.0])
    u_drive = np.array([185.0, 185.0, 35.0, 0.0])
    assert effort_indexes(u, u_drive, 200.0)["sat_frac"] == pytest.approx(0.5)


def test_oscillation_counts_a_limit_cycle_and_not_the_friction_flips():
    t = np.arange(0.0, 20.0, 1e-3)
    flips = 1.7e6 * np.tanh(20 * np.sin(2 * np.pi * 0.05 * t))  # friction pressure, one period
    smooth = oscillation(flips, 1e-3, 20.0, 0.5e6)
    assert smooth["osc_per_period"] == pytest.approx(1.0)
    cycling = oscillation(flips + 0.5e6 * np.sin(2 * np.pi * 5.4 * t), 1e-3, 20.0, 0.5e6)
    # (a ripple peak or two is absorbed by the steep flips)
    assert cycling["osc_hz"] == pytest.approx(5.4, rel=0.05)
    assert cycling["osc_swing"] == pytest.approx(1.0e6, rel=0.02)  # peak-to-trough of the ripple
    # a ripple below the prominence is not counted
    assert oscillation(flips + 0.1e6 * np.sin(2 * np.pi * 5.4 * t), 1e-3, 20.0, 0.5e6)[
        "osc_per_period"
    ] == pytest.approx(1.0)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"dt": 0.0},
        {"period": -1.0},
        {"prominence": 0.0},
        {"signal": np.zeros(2)},
        {"signal": np.zeros((2, 5))},
    ],
)
def test_oscillation_rejects_bad_input_with_a_clear_error(kwargs):
    args = {"signal": np.zeros(10), "dt": 1e-3, "period": 1.0, "prominence": 1.0, **kwargs}
    with pytest.raises(ValueError, match="oscillation needs"):
        oscillation(**args)
