"""LESO math against pyadrc, and the ADRC and oracle controllers (issue 12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ehakit.contrib import leso


def test_discrete_gains_tend_to_the_bandwidth_gains():
    """L / Ts -> [4 wo, 6 wo², 4 wo³, wo⁴] as wo Ts -> 0, and the poles sit at exp(-wo Ts)."""
    wo = 300.0
    for n in (2, 3, 4):
        gains = np.zeros(n)
        leso.discrete_gains(n, wo, 1e-7, gains)
        assert gains / 1e-7 == pytest.approx(leso.continuous_gains(n, wo), rel=1e-4)
        ts = 1e-3
        leso.discrete_gains(n, wo, ts, gains)
        ad = np.array([[ts ** (j - i) / math.factorial(j - i) if j >= i else 0.0
                        for j in range(n)] for i in range(n)])  # fmt: skip
        c = np.zeros((1, n))
        c[0, 0] = 1.0
        poles = np.linalg.eigvals((np.eye(n) - gains[:, None] @ c) @ ad)
        assert np.allclose(poles, np.exp(-wo * ts), atol=2e-4)  # an n-fold root


def test_leso_update_and_law_equal_pyadrc_for_a_second_order_plant():
    """pyadrc.StateSpace(order=2): 3 states, the case it covers. Same inputs, same z, same u."""
    pyadrc = pytest.importorskip("pyadrc")
    ts, b0, wc, k_eso = 1e-3, 67.0, 40.0, 8.0
    ref_ctrl = pyadrc.StateSpace(order=2, delta=ts, b0=b0, w_cl=wc, k_eso=k_eso)
    gains = np.zeros(3)
    leso.discrete_gains(3, k_eso * wc, ts, gains)
    assert gains == pytest.approx(ref_ctrl.L.ravel(), rel=1e-13)
    rng = np.random.default_rng(3)
    ys = np.cumsum(rng.normal(0.0, 1e-3, 500)) + 0.3
    rs = 0.3 + 0.1 * np.sin(np.arange(500) * 0.01)
    z = np.zeros(3)
    u_prev = 0.0
    worst_z = worst_u = 0.0
    for y, r in zip(ys, rs, strict=True):
        u_ref = ref_ctrl(float(y), u_prev, float(r))
        leso.chain_predict(z, 3, b0, u_prev, ts)
        leso.correct(z, 3, gains, float(y))
        u = leso.law(z, 3, wc, b0, np.array([r, 0.0, 0.0]), np.inf)
        zr = ref_ctrl.eso_states.ravel()
        worst_z = max(worst_z, np.max(np.abs(z - zr) / (np.abs(zr) + 1e-9)))
        worst_u = max(worst_u, abs(u - u_ref) / (abs(u_ref) + 1e-9))
        u_prev = u_ref
    print(f"pyadrc cross-check: worst relative difference z {worst_z:.1e}, u {worst_u:.1e}")
    assert worst_z < 1e-9 and worst_u < 1e-9, (worst_z, worst_u)


def test_leso_estimates_a_constant_disturbance_on_a_chain():
    """y''' = b0 u + f with f constant: the 4-state LESO's f estimate converges to f."""
    ts, b0, f, wo = 1e-3, 67.0, -3.0e4, 400.0
    gains = np.zeros(4)
    leso.discrete_gains(4, wo, ts, gains)
    x = np.zeros(4)  # true [y, y', y'', f] of the chain
    x[3] = f
    z = np.zeros(4)
    u = 0.0
    for k in range(200):
        u = 100.0 * np.sin(0.05 * k)
        leso.correct(z, 4, gains, x[0])
        leso.chain_predict(z, 4, b0, u, ts)
        leso.chain_predict(x, 4, b0, u, ts)
    leso.correct(z, 4, gains, x[0])
    assert z == pytest.approx(x, rel=1e-6)
