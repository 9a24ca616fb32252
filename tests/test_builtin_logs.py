"""The built-ins through the plug-in door give the logs they gave before it existed.

``tests/data/builtin_logs.json`` holds SHA-256 hashes of every full log (23 columns,
float64 bytes) of the 4 controllers x 3 scenarios, and of 50 ``Controller.update``
commands, computed with the code before the step interface (the kernel dispatched on an
integer ``kind``; ``code`` in the file names the commit), in two configurations: the
rig and ESMO steps of that time (``air-friction-rig``, 10 Euler steps; these hashes were
also recorded from 4401f26 before the refactor and agree) and today's default settings on
``table1-low-leak`` (the default rig when they were recorded; the default is a posterior
rig since issue 19, so the configuration names its rig). Equal
hashes mean bit-identical logs. They depend on numba's and the C library's arithmetic: on
another numba version the test is skipped with the reason.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numba
import numpy as np
import pytest

import ehakit as ek

FIXTURE = json.loads((Path(__file__).parent / "data" / "builtin_logs.json").read_text())
CASES = [(label, case) for label, cfg in FIXTURE["configs"].items() for case in sorted(cfg["runs"])]

pytestmark = pytest.mark.skipif(
    FIXTURE["numba"] != numba.__version__,
    reason=f"hashes recorded with numba {FIXTURE['numba']}, running {numba.__version__}",
)


def _setup(label: str):
    cfg = FIXTURE["configs"][label]
    rig = ek.load_rig(cfg["rig"]) if cfg["rig"] else ek.load_rig()
    return cfg, rig, cfg["overrides"]


@pytest.mark.parametrize(("label", "case"), CASES)
def test_builtin_log_is_bit_identical_to_the_kind_dispatch_kernel(label, case):
    cfg, rig, over = _setup(label)
    scenario, name = case.split("/")
    log = np.ascontiguousarray(ek.simulate(ek.make_controller(name, **over), scenario, rig).log)
    want = cfg["runs"][case]
    assert list(log.shape) == want["shape"]
    if hashlib.sha256(log.tobytes()).hexdigest() != want["sha256"]:
        np.testing.assert_array_equal(log[-1], np.array(want["last_row"]))
        pytest.fail(f"{label}, {case}: log differs from the recorded one (last row equal)")


@pytest.mark.parametrize("label", sorted(FIXTURE["configs"]))
def test_update_is_bit_identical_to_the_kind_dispatch_code(label):
    cfg, _, over = _setup(label)
    c = ek.make_controller("esmobc", **over)
    state = c.init(0.01)
    us = []
    for k in range(50):
        u, state = c.update(state, 0.01 + 1e-4 * k, (0.02, 0.1, 0.0), 1e-3)
        us.append(u)
    assert hashlib.sha256(np.array(us).tobytes()).hexdigest() == cfg["update_esmobc"]
