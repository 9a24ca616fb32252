"""The built-ins through the plug-in door give the logs they gave before it existed.

``tests/data/builtin_logs.json`` was recorded with the code before the step interface
(commit 4401f26, where the kernel dispatched on an integer ``kind``): a SHA-256 of every
full log (23 columns, float64 bytes) of the 4 controllers x 3 scenarios on the default
rig, and of 50 ``Controller.update`` commands. Equal hashes mean bit-identical logs. The
hashes depend on numba's and the C library's arithmetic; on another numba version the
test is skipped with the reason.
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
CASES = sorted(FIXTURE["runs"])

pytestmark = pytest.mark.skipif(
    FIXTURE["numba"] != numba.__version__,
    reason=f"hashes recorded with numba {FIXTURE['numba']}, running {numba.__version__}",
)


@pytest.fixture(scope="module")
def rig():
    return ek.load_rig("default-rig")


@pytest.mark.parametrize("case", CASES)
def test_builtin_log_is_bit_identical_to_the_kind_dispatch_kernel(case, rig):
    scenario, name = case.split("/")
    log = np.ascontiguousarray(ek.simulate(ek.make_controller(name), scenario, rig).log)
    want = FIXTURE["runs"][case]
    assert list(log.shape) == want["shape"]
    if hashlib.sha256(log.tobytes()).hexdigest() != want["sha256"]:
        np.testing.assert_array_equal(log[-1], np.array(want["last_row"]))
        pytest.fail(f"{case}: log differs from the recorded one (last row equal)")


def test_update_is_bit_identical_to_the_kind_dispatch_code():
    c = ek.make_controller("esmobc")
    state = c.init(0.01)
    us = []
    for k in range(50):
        u, state = c.update(state, 0.01 + 1e-4 * k, (0.02, 0.1, 0.0), 1e-3)
        us.append(u)
    assert hashlib.sha256(np.array(us).tobytes()).hexdigest() == FIXTURE["update_esmobc"]
