"""The real-time loop runs the simulator's controller code and reproduces its commands."""

from __future__ import annotations

import numpy as np
import pytest

import ehakit as ek
from ehakit.runtime import SimulatedHardware, run_loop


@pytest.fixture(scope="module")
def short_fast():
    return ek.load_scenario("fast-light").with_overrides({"duration": 1.0, "eval_window": 0.5})


@pytest.mark.parametrize("name", ["esmobc", "pid", "pidvff", "stw"])
def test_dry_run_on_simulated_hardware_reproduces_simulate_bit_for_bit(name, short_fast):
    rig = ek.load_rig("air-friction-rig")
    controller = ek.make_controller(name)
    reference_run = ek.simulate(controller, short_fast, rig)
    hardware = SimulatedHardware(rig, short_fast.start_angle, short_fast.load_mass)
    log = run_loop(
        controller,
        hardware,
        short_fast.reference,
        rig.timing.sample_time,
        short_fast.n_steps(rig.timing.sample_time),
        pump_speed_max=rig.plant.pump_speed_max,
        clock=lambda: 0.0,
        sleep=lambda s: None,
    )
    # Same compiled per-sample code and the same plant kernels: no tolerance is needed.
    np.testing.assert_array_equal(log.command, reference_run["u"])
    np.testing.assert_array_equal(log.angle, reference_run["y"])


def test_loop_counts_samples_that_finish_after_their_deadline(short_fast):
    rig = ek.load_rig("air-friction-rig")
    ticks = iter(np.arange(0, 10, 0.0015))  # every sample takes 1.5 ms of a 1 ms period
    log = run_loop(
        ek.make_controller("pid"),
        SimulatedHardware(rig, short_fast.start_angle),
        short_fast.reference,
        1e-3,
        20,
        clock=lambda: next(ticks),
        sleep=lambda s: None,
    )
    assert log.missed_deadlines > 10


def test_loop_rejects_a_non_positive_sample_time(short_fast):
    rig = ek.load_rig("air-friction-rig")
    with pytest.raises(ValueError, match="sample_time"):
        run_loop(
            ek.make_controller("pid"), SimulatedHardware(rig, 0.0), short_fast.reference, 0.0, 10
        )
