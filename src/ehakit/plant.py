"""The truth plant: chambers, valves, friction, load, pump and motor (eqs. 1-5 and more).

State ``x = [theta, omega, P1, P2, n]`` in [rad, rad/s, Pa abs, Pa abs, rad/s]; ``n`` is the
pump speed. The held driver command ``u`` [rad/s] enters through the motor lag. Every flow
uses the smooth orifice law of equations.md §9, so the right-hand side has no kinks except
where a chamber is at its vapour-pressure floor. The plant never sees a controller.
"""

from __future__ import annotations

import math

import numpy as np

from ehakit._jit import index_of, njit, pack
from ehakit.model import stribeck_shape
from ehakit.params.rig import PlantParams

N_STATE = 5
THETA, OMEGA, P1, P2, PUMP = range(N_STATE)

_I = index_of(PlantParams)
JA = _I["Ja"]
DA = _I["Da"]
BA = _I["Ba"]
AF = _I["Af"]
TAU1 = _I["tau1"]
TAU2 = _I["tau2"]
MASS = _I["mass"]
RADIUS = _I["pulley_radius"]
GRAV = _I["gravity"]
BETA = _I["beta"]
AIR = _I["air_fraction"]
CT = _I["Ct"]
PUMP_SHARE = _I["pump_leak_share"]
DP = _I["Dp"]
V01 = _I["V01"]
V02 = _I["V02"]
RHO = _I["rho"]
PTANK = _I["p_tank"]
PVAP = _I["p_vapour"]
PLOW0 = _I["p_low_initial"]
CD = _I["Cd"]
PCRIT = _I["p_critical"]
ALEAK = _I["leak_area"]
MU_CRACK = _I["makeup_crack"]
MU_OPEN = _I["makeup_open"]
MU_AREA = _I["makeup_area"]
RV_SET = _I["relief_setting"]
RV_OVER = _I["relief_override"]
RV_AREA = _I["relief_area"]
POCV_CRACK = _I["pocv_speed_crack"]
POCV_OPEN = _I["pocv_speed_open"]
NMAX = _I["pump_speed_max"]
ACCMAX = _I["pump_accel_max"]
TAUM = _I["motor_time_constant"]
DEADBAND = _I["driver_deadband"]

# Width of the band above vapour pressure in which outflow from a chamber fades out [Pa].
FLOOR_BAND = 1.0e4
# Smallest chamber volume, as a share of its dead volume, before a run counts as broken.
MIN_VOLUME_SHARE = 0.02


def pack_plant(plant: PlantParams) -> np.ndarray:
    """Pack the truth plant into the float64 vector the kernels read."""
    return pack(plant)


@njit
def smoothstep(s):
    """C¹ ramp from 0 (s <= 0) to 1 (s >= 1)."""
    if s <= 0.0:
        return 0.0
    if s >= 1.0:
        return 1.0
    return s * s * (3.0 - 2.0 * s)


@njit
def orifice_flow(dp, area, cd, rho, p_crit):
    """Q = Cd A sqrt(2/rho) dp / (dp² + p_crit²)^(1/4) [m³/s]: laminar near 0, turbulent above."""
    return cd * area * math.sqrt(2.0 / rho) * dp / math.sqrt(math.sqrt(dp * dp + p_crit * p_crit))


@njit
def valve_flow(dp, crack, open_range, area_max, p):
    """Flow of a direct-acting valve opened by its own pressure drop ``dp`` [m³/s]."""
    frac = smoothstep((dp - crack) / open_range)
    area = frac * (area_max - p[ALEAK]) + p[ALEAK]
    return orifice_flow(dp, area, p[CD], p[RHO], p[PCRIT])


@njit
def bulk_modulus(pressure, p):
    """Effective bulk modulus of oil with isothermal entrained air [Pa] at ``pressure`` [Pa abs]."""
    air = p[AIR]
    if air <= 0.0:
        return p[BETA]
    pr = max(pressure, p[PVAP])
    ratio = p[PTANK] / pr
    return ((1.0 - air) + air * ratio) / ((1.0 - air) / p[BETA] + air * ratio / pr)


@njit
def valve_flows(x, p):
    """Relief and make-up flows ``(Qv3, Qv4, Qv5, Qv6)`` [m³/s].

    Qv3/Qv4 leave chambers 1/2 to the tank; Qv5/Qv6 enter them from the tank.
    """
    pt = p[PTANK]
    qv3 = valve_flow(x[P1] - pt, p[RV_SET], p[RV_OVER], p[RV_AREA], p)
    qv4 = valve_flow(x[P2] - pt, p[RV_SET], p[RV_OVER], p[RV_AREA], p)
    qv5 = valve_flow(pt - x[P1], p[MU_CRACK], p[MU_OPEN], p[MU_AREA], p)
    qv6 = valve_flow(pt - x[P2], p[MU_CRACK], p[MU_OPEN], p[MU_AREA], p)
    return qv3, qv4, qv5, qv6


@njit
def _floored(q, pressure, p):
    """Fade a chamber's net outflow as its pressure nears vapour pressure (cavitation)."""
    if q >= 0.0:
        return q
    return q * smoothstep((pressure - p[PVAP]) / FLOOR_BAND)


@njit
def plant_rhs(x, u, p, dx):
    """Write dx/dt of the truth plant into ``dx`` for held driver command ``u`` [rad/s]."""
    theta = x[THETA]
    omega = x[OMEGA]
    p1 = x[P1]
    p2 = x[P2]
    n = x[PUMP]
    pl = p1 - p2
    # Pilot-operated check valves V1/V2 pass the pump flow once the pump builds pilot pressure.
    gate = smoothstep((abs(n) - p[POCV_CRACK]) / (p[POCV_OPEN] - p[POCV_CRACK]))
    cp = p[CT] * p[PUMP_SHARE]
    ca = p[CT] - cp
    q_pump = gate * (p[DP] * n - cp * pl)
    qv3, qv4, qv5, qv6 = valve_flows(x, p)
    q1 = q_pump - p[DA] * omega - ca * pl + qv5 - qv3
    q2 = -q_pump + p[DA] * omega + ca * pl + qv6 - qv4
    v1 = p[V01] + p[DA] * theta
    v2 = p[V02] - p[DA] * theta
    r = p[RADIUS]
    inertia = p[JA] + p[MASS] * r * r
    torque = (
        p[DA] * pl
        - p[BA] * omega
        - p[AF] * stribeck_shape(omega, p[TAU1], p[TAU2])
        - p[MASS] * p[GRAV] * r
    )
    dx[THETA] = omega
    dx[OMEGA] = torque / inertia
    dx[P1] = bulk_modulus(p1, p) / v1 * _floored(q1, p1, p)
    dx[P2] = bulk_modulus(p2, p) / v2 * _floored(q2, p2, p)
    if p[TAUM] > 0.0:
        slew = p[ACCMAX]
        dx[PUMP] = slew * math.tanh((u - n) / (p[TAUM] * slew))
    else:
        dx[PUMP] = 0.0


@njit
def driver_output(u_cmd, p):
    """What the driver asks of the motor: deadband, then saturation at the pump limit [rad/s]."""
    db = p[DEADBAND]
    if u_cmd > db:
        u = u_cmd - db
    elif u_cmd < -db:
        u = u_cmd + db
    else:
        u = 0.0
    nmax = p[NMAX]
    return min(max(u, -nmax), nmax)


@njit
def rk4_step(x, u, p, h, k1, k2, k3, k4, tmp):
    """Advance ``x`` in place by one classical RK4 step of ``h`` seconds (work arrays given)."""
    n = x.shape[0]
    plant_rhs(x, u, p, k1)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * h * k1[i]
    plant_rhs(tmp, u, p, k2)
    for i in range(n):
        tmp[i] = x[i] + 0.5 * h * k2[i]
    plant_rhs(tmp, u, p, k3)
    for i in range(n):
        tmp[i] = x[i] + h * k3[i]
    plant_rhs(tmp, u, p, k4)
    for i in range(n):
        x[i] += h / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i])


@njit
def plant_health(x, p):
    """0 if the state is usable, else a code: 1 non-finite, 2 chamber crushed, 3 over-pressure."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return 1
    v1 = p[V01] + p[DA] * x[THETA]
    v2 = p[V02] - p[DA] * x[THETA]
    if v1 < MIN_VOLUME_SHARE * p[V01] or v2 < MIN_VOLUME_SHARE * p[V02]:
        return 2
    limit = 10.0 * (p[PTANK] + p[RV_SET] + p[RV_OVER])
    if x[P1] > limit or x[P2] > limit or x[P1] < 0.0 or x[P2] < 0.0:
        return 3
    return 0


HEALTH_MESSAGES = {
    1: "a state became NaN or infinite",
    2: "the actuator ran past its mechanical range (a chamber volume collapsed)",
    3: "a chamber pressure left the physical range",
    4: "the controller or observer output became NaN or infinite",
}


def initial_state(plant: PlantParams, theta0: float) -> np.ndarray:
    """Rest at ``theta0`` [rad] with the load held: Da·PL = m g r, lower chamber at its preset."""
    pl = plant.load_torque / plant.Da
    low = plant.p_low_initial
    p1, p2 = (low + pl, low) if pl >= 0 else (low, low - pl)
    return np.array([theta0, 0.0, p1, p2, 0.0], dtype=np.float64)
