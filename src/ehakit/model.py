"""The control-design model of eqs. (6)-(7): f1, f2, g2, written once.

State x = [theta, theta_dot, Da*PL/Ja] in [rad, rad/s, rad/s²]. Every function takes the
packed :class:`~ehakit.params.ModelParams` vector ``m`` (see :func:`pack_model`).
The ESMO and the ESMOBC both call these; nothing else re-derives them.
"""

from __future__ import annotations

import math

import numpy as np

from ehakit._jit import index_of, njit, pack
from ehakit.params.rig import ModelParams

_I = index_of(ModelParams)
JA, DA, BA, AF, TAU1, TAU2, CT, BETA, DP, V01, V02 = (
    _I[k] for k in ("Ja", "Da", "Ba", "Af", "tau1", "tau2", "Ct", "beta", "Dp", "V01", "V02")
)


def pack_model(model: ModelParams) -> np.ndarray:
    """Pack the nominal model into the float64 vector the kernels read."""
    return pack(model)


@njit
def stribeck_shape(v, tau1, tau2):
    """Friction shape Sf(v) = tanh(tau1 v) - tanh(tau2 v) [-]; v in rad/s."""
    return math.tanh(tau1 * v) - math.tanh(tau2 * v)


@njit
def chamber_stiffness(m, x1):
    """Kb(x1) = beta/(V01 + Da x1) + beta/(V02 - Da x1) [Pa/m³]."""
    return m[BETA] / (m[V01] + m[DA] * x1) + m[BETA] / (m[V02] - m[DA] * x1)


@njit
def f1(m, x2):
    """Friction acceleration f1(x2) = -(Ba x2 + Af Sf(x2)) / Ja [rad/s²]."""
    return -(m[BA] * x2 + m[AF] * stribeck_shape(x2, m[TAU1], m[TAU2])) / m[JA]


@njit
def f2(m, x1, x2, x3):
    """Pressure-term drift f2(x) = -Kb (Da²/Ja x2 + Ct x3) [rad/s³]."""
    return -chamber_stiffness(m, x1) * (m[DA] * m[DA] / m[JA] * x2 + m[CT] * x3)


@njit
def g2(m, x1):
    """Input gain g2(x1) = Kb Da Dp / Ja [rad/s³ per rad/s of pump speed]."""
    return chamber_stiffness(m, x1) * m[DA] * m[DP] / m[JA]
