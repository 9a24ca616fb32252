"""The analysis's one-sample map is the simulator's loop, sample for sample."""

from __future__ import annotations

import numpy as np
import pytest

import ehakit as ek
from ehakit.analysis.loop import LoopMap, advance
from ehakit.scenario import load_scenario

#: The rig these checks were written on (the default until issue 19): an ideal motor and
#: no delay, so the loop state has no pump speed.
RIG = "table1-low-leak"


@pytest.mark.parametrize(
    ("name", "overrides"),
    [
        ("esmobc", {}),
        ("pidvff", {}),
        ("esmobc", {"sensor.delay_samples": 2}),
    ],
)
def test_loop_map_reproduces_simulate_sample_for_sample(name, overrides):
    # Same compiled parts, same order: the angle and the command must agree exactly (bit
    # for bit; 1e-12 only guards against a different but equivalent float order).
    controller = ek.make_controller(name)
    rig = ek.load_rig(RIG).with_overrides(overrides) if overrides else ek.load_rig(RIG)
    scen = load_scenario("fast-light").with_overrides({"duration": 2.0, "eval_window": 1.0})
    run = ek.simulate(controller, scen, rig)
    loop = LoopMap.from_parts(controller, scen, rig, ideal_sensor=False)
    s = loop.initial_state()
    theta, u = [], []
    for k in range(len(run.time)):
        theta.append(s.x[0])
        args = (*loop.parts, loop.plant, loop.controller, loop.model, loop.observer,
                loop.reference)  # fmt: skip
        status, u_k = advance(*args, loop.counts, s.x, s.cs, s.xh, s.queue, k, 1,
                              loop.sample_time, loop.substeps, loop.ideal_motor)  # fmt: skip
        assert status == 0
        u.append(u_k)
    np.testing.assert_allclose(theta, run["theta"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(u, run["u"], rtol=1e-12, atol=1e-9)


def test_pack_unpack_round_trip_and_names():
    loop = LoopMap.from_parts(
        ek.make_controller("esmobc"), load_scenario("slow-light"), ek.load_rig(RIG)
    )
    state = loop.run(loop.initial_state(), 50)
    z = loop.pack(state)
    assert loop.names == ("theta", "omega", "P1", "P2", "a1f", "a2f", "xh1", "xh2", "xh3", "xhe")
    np.testing.assert_array_equal(loop.pack(loop.unpack(z, state)), z)
