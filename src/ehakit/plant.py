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
from ehakit._vmath import tanh as vtanh
from ehakit._vmath import tanh2 as vtanh2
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
INV_FLOOR_BAND = 1.0 / FLOOR_BAND
# Smallest chamber volume, as a share of its dead volume, before a run counts as broken.
MIN_VOLUME_SHARE = 0.02

# Derived constants appended to the packed vector by pack_plant, so the right-hand side
# multiplies where it would otherwise divide by a per-run constant.
N_PLANT = len(_I)
(
    GATE_INV,  # 1/(pocv_speed_open - pocv_speed_crack) [s/rad]
    CP,  # pump-side leakage Ct·share [m³/(s·Pa)]
    CA,  # actuator-side leakage Ct - Cp [m³/(s·Pa)]
    KOR,  # orifice constant Cd sqrt(2/rho) [m^1.5/kg^0.5]
    PC2,  # p_critical² [Pa²]
    RV_INV,  # 1/relief_override [1/Pa]
    MU_INV,  # 1/makeup_open [1/Pa]
    INV_INERTIA,  # 1/(Ja + m r²) [1/(kg·m²)]
    LOAD_TORQUE,  # m g r [N·m]
    AIR1,  # 1 - air_fraction [-]
    AIR_PT,  # air_fraction·p_tank [Pa]
    AIR_PT_BETA,  # air_fraction·p_tank·beta [Pa²]
    MOTOR_INV,  # 1/(motor_time_constant·pump_accel_max) [s/rad], 0 for an ideal motor
) = range(N_PLANT, N_PLANT + 13)
N_PACKED = N_PLANT + 13


def pack_plant(plant: PlantParams) -> np.ndarray:
    """Pack the truth plant into the float64 vector the kernels read.

    The first :data:`N_PLANT` entries are the fields in order; derived constants follow.
    """
    raw = pack(plant)
    cp = plant.Ct * plant.pump_leak_share
    taum, slew = plant.motor_time_constant, plant.pump_accel_max
    derived = [
        1.0 / (plant.pocv_speed_open - plant.pocv_speed_crack),
        cp,
        plant.Ct - cp,
        plant.Cd * math.sqrt(2.0 / plant.rho),
        plant.p_critical * plant.p_critical,
        1.0 / plant.relief_override,
        1.0 / plant.makeup_open,
        1.0 / (plant.Ja + plant.mass * plant.pulley_radius * plant.pulley_radius),
        plant.mass * plant.gravity * plant.pulley_radius,
        1.0 - plant.air_fraction,
        plant.air_fraction * plant.p_tank,
        plant.air_fraction * plant.p_tank * plant.beta,
        1.0 / (taum * slew) if taum > 0.0 else 0.0,
    ]
    return np.concatenate([raw, np.array(derived, dtype=np.float64)])


# Parameter access: every core function reads parameter K of its run as p[at + K * step].
# A packed vector (pack_plant) is (at, step) = (0, 1); the batch engine stores runs
# interleaved, parameter-major, and passes (lane, lanes), so a loop over lanes reads
# consecutive memory and vectorises.


@njit(inline="always")
def smoothstep(s):
    """C¹ ramp from 0 (s <= 0) to 1 (s >= 1), branch-free (clamp, then 3s² - 2s³)."""
    s = 0.0 if s < 0.0 else s
    s = 1.0 if s > 1.0 else s
    return s * s * (3.0 - 2.0 * s)


@njit
def orifice_flow(dp, area, cd, rho, p_crit):
    """Q = Cd A sqrt(2/rho) dp / (dp² + p_crit²)^(1/4) [m³/s]: laminar near 0, turbulent above."""
    return cd * area * math.sqrt(2.0 / rho) * dp / math.sqrt(math.sqrt(dp * dp + p_crit * p_crit))


@njit(inline="always")
def _area(dp, crack, inv_range, area_max, p, at, step):
    """Open area [m²] of a direct-acting valve at its own pressure drop ``dp`` [Pa]."""
    leak = p[at + ALEAK * step]
    return smoothstep((dp - crack) * inv_range) * (area_max - leak) + leak


@njit
def valve_flow(dp, crack, open_range, area_max, p):
    """Flow of a direct-acting valve opened by its own pressure drop ``dp`` [m³/s]."""
    area = _area(dp, crack, 1.0 / open_range, area_max, p, 0, 1)
    return orifice_flow(dp, area, p[CD], p[RHO], p[PCRIT])


@njit(inline="always")
def _valves(p1, p2, p, at, step):
    """Relief and make-up flows ``(Qv3, Qv4, Qv5, Qv6)`` [m³/s] at chamber pressures [Pa abs].

    The relief valve and the make-up valve of a chamber see opposite drops ``±dp``, so they
    share the orifice factor 1/(dp² + p_crit²)^(1/4); the two chambers' factors share one
    division: four roots and one division in all.
    """
    pt = p[at + PTANK * step]
    k = p[at + KOR * step]
    pc2 = p[at + PC2 * step]
    rv_set, rv_inv, rv_area = p[at + RV_SET * step], p[at + RV_INV * step], p[at + RV_AREA * step]
    mu_crack, mu_inv = p[at + MU_CRACK * step], p[at + MU_INV * step]
    mu_area = p[at + MU_AREA * step]
    d1 = p1 - pt
    d2 = p2 - pt
    r1 = math.sqrt(math.sqrt(d1 * d1 + pc2))
    r2 = math.sqrt(math.sqrt(d2 * d2 + pc2))
    kr = k / (r1 * r2)
    g1 = kr * r2
    g2 = kr * r1
    qv3 = g1 * _area(d1, rv_set, rv_inv, rv_area, p, at, step) * d1
    qv4 = g2 * _area(d2, rv_set, rv_inv, rv_area, p, at, step) * d2
    qv5 = g1 * _area(-d1, mu_crack, mu_inv, mu_area, p, at, step) * -d1
    qv6 = g2 * _area(-d2, mu_crack, mu_inv, mu_area, p, at, step) * -d2
    return qv3, qv4, qv5, qv6


@njit
def valve_flows(x, p):
    """Relief and make-up flows ``(Qv3, Qv4, Qv5, Qv6)`` [m³/s].

    Qv3/Qv4 leave chambers 1/2 to the tank; Qv5/Qv6 enter them from the tank.
    """
    return _valves(x[P1], x[P2], p, 0, 1)


@njit(inline="always")
def _bulk_terms(pressure, p, at, step):
    """``(num, den)`` with beta_eff = num/den [Pa]: the formula below times beta·P²."""
    beta = p[at + BETA * step]
    pv = p[at + PVAP * step]
    air1 = p[at + AIR1 * step]
    pr = pv if pressure < pv else pressure
    num = beta * pr * (air1 * pr + p[at + AIR_PT * step])
    den = air1 * pr * pr + p[at + AIR_PT_BETA * step]
    air = p[at + AIR * step] > 0.0
    return (num if air else beta), (den if air else 1.0)


@njit
def bulk_modulus(pressure, p):
    """Effective bulk modulus of oil with isothermal entrained air [Pa] at ``pressure`` [Pa abs].

    beta_eff = ((1 - a) + a pt/P) / ((1 - a)/beta + a pt/P²), P floored at vapour pressure.
    """
    num, den = _bulk_terms(pressure, p, 0, 1)
    return num / den


@njit(inline="always")
def _chamber_terms(pressure, q, volume, p, at, step):
    """dP/dt = beta_eff(P)/V · Q [Pa/s] as ``(num, den)``, for net inflow ``q`` [m³/s].

    Outflow fades as the pressure nears vapour pressure (cavitation floor).
    """
    num, den = _bulk_terms(pressure, p, at, step)
    faded = q * smoothstep((pressure - p[at + PVAP * step]) * INV_FLOOR_BAND)
    return num * (q if q >= 0.0 else faded), den * volume


@njit(inline="always")
def rhs(theta, omega, p1, p2, n, u, p, at, step, lag):
    """dx/dt of the truth plant for the state scalars and held driver command ``u`` [rad/s].

    Branch-free and call-free (selects, sqrt, :func:`ehakit._vmath.tanh`), so a loop over
    runs that calls it vectorises. ``lag`` False promises that no run has a motor lag
    (motor_time_constant = 0), which skips the motor's tanh. Returns the five derivatives
    in state order. Cost: 4 square roots, 3 divisions (4 with ``lag``), 3 tanh bodies.
    """
    pl = p1 - p2
    da = p[at + DA * step]
    ca = p[at + CA * step]
    # Pilot-operated check valves V1/V2 pass the pump flow once the pump builds pilot pressure.
    gate = smoothstep((abs(n) - p[at + POCV_CRACK * step]) * p[at + GATE_INV * step])
    q_pump = gate * (p[at + DP * step] * n - p[at + CP * step] * pl)
    qv3, qv4, qv5, qv6 = _valves(p1, p2, p, at, step)
    q1 = q_pump - da * omega - ca * pl + qv5 - qv3
    q2 = -q_pump + da * omega + ca * pl + qv6 - qv4
    v1 = p[at + V01 * step] + da * theta
    v2 = p[at + V02 * step] - da * theta
    t1, t2 = vtanh2(p[at + TAU1 * step] * omega, p[at + TAU2 * step] * omega)
    torque = (
        da * pl - p[at + BA * step] * omega - p[at + AF * step] * (t1 - t2)
        - p[at + LOAD_TORQUE * step]
    )  # fmt: skip
    n1, e1 = _chamber_terms(p1, q1, v1, p, at, step)
    n2, e2 = _chamber_terms(p2, q2, v2, p, at, step)
    inv = 1.0 / (e1 * e2)
    motor = 0.0
    if lag:
        motor = p[at + ACCMAX * step] * vtanh((u - n) * p[at + MOTOR_INV * step])
        motor = motor if p[at + TAUM * step] > 0.0 else 0.0
    return (
        omega,
        torque * p[at + INV_INERTIA * step],
        n1 * e2 * inv,
        n2 * e1 * inv,
        motor,
    )


@njit
def rhs_call(theta, omega, p1, p2, n, u, p, at, step, lag):
    """:func:`rhs` as an ordinary compiled call (inlining it everywhere is slow to compile)."""
    return rhs(theta, omega, p1, p2, n, u, p, at, step, lag)


@njit
def plant_rhs(x, u, p, dx):
    """Write dx/dt of the truth plant into ``dx`` for held driver command ``u`` [rad/s]."""
    lag = p[TAUM] > 0.0
    d0, d1, d2, d3, d4 = rhs_call(x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP], u, p, 0, 1, lag)
    dx[THETA] = d0
    dx[OMEGA] = d1
    dx[P1] = d2
    dx[P2] = d3
    dx[PUMP] = d4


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


@njit(inline="always")
def drive(x, u_cmd, p):
    """Driver output for the command ``u_cmd`` [rad/s] (:func:`driver_output`); an ideal
    motor (no lag: ``p[TAUM] <= 0``) reaches it at once, so the pump speed in ``x`` is set
    to it. Returns the driver output [rad/s], the input of :func:`hold`."""
    u_drive = driver_output(u_cmd, p)
    if p[TAUM] <= 0.0:
        x[PUMP] = u_drive
    return u_drive


@njit(inline="always")
def floor_pressure(pressure, p_vapour):
    """Clamp a chamber pressure at the end of an integration step to the vapour pressure.

    The fade of outflow near the floor (:func:`_chamber_terms`) is too gentle for pure
    oil at a 100 us step: the flow can push the pressure through it within one step.
    A NaN passes through unchanged, so a broken run is still reported as broken.
    """
    return p_vapour if pressure < p_vapour else pressure


@njit
def rk4_at(theta, omega, p1, p2, n, u, p, at, step, lag, h):
    """One classical RK4 step of ``h`` seconds on the state scalars; returns the new state.

    Parameters are read as in :func:`rhs`. The batch engine's
    :func:`ehakit.sim.kernel.rk4_lanes` does the same arithmetic one stage at a time over
    many runs; change both together.
    """
    hh = 0.5 * h
    a0, a1, a2, a3, a4 = rhs_call(theta, omega, p1, p2, n, u, p, at, step, lag)
    b0, b1, b2, b3, b4 = rhs_call(
        theta + hh * a0,
        omega + hh * a1,
        p1 + hh * a2,
        p2 + hh * a3,
        n + hh * a4,
        u,
        p,
        at,
        step,
        lag,
    )
    c0, c1, c2, c3, c4 = rhs_call(
        theta + hh * b0,
        omega + hh * b1,
        p1 + hh * b2,
        p2 + hh * b3,
        n + hh * b4,
        u,
        p,
        at,
        step,
        lag,
    )
    d0, d1, d2, d3, d4 = rhs_call(
        theta + h * c0, omega + h * c1, p1 + h * c2, p2 + h * c3, n + h * c4, u, p, at, step, lag
    )
    w = h / 6.0
    pv = p[at + PVAP * step]
    return (
        theta + w * (a0 + 2.0 * b0 + 2.0 * c0 + d0),
        omega + w * (a1 + 2.0 * b1 + 2.0 * c1 + d1),
        floor_pressure(p1 + w * (a2 + 2.0 * b2 + 2.0 * c2 + d2), pv),
        floor_pressure(p2 + w * (a3 + 2.0 * b3 + 2.0 * c3 + d3), pv),
        n + w * (a4 + 2.0 * b4 + 2.0 * c4 + d4),
    )


@njit
def rk4(theta, omega, p1, p2, n, u, p, h):
    """One RK4 step of ``h`` seconds on the state scalars, packed vector ``p``; new state."""
    return rk4_at(theta, omega, p1, p2, n, u, p, 0, 1, p[TAUM] > 0.0, h)


@njit
def hold(x, u_drive, p, h, substeps):
    """Integrate ``x`` in place over ``substeps`` RK4 steps of ``h`` s with ``u_drive`` held.

    One sample period of the zero-order hold; the engine, the analysis and the simulated
    hardware all advance the plant through this function.
    """
    th, om, pa, pb, n = x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP]
    for _ in range(substeps):
        th, om, pa, pb, n = rk4(th, om, pa, pb, n, u_drive, p, h)
    x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP] = th, om, pa, pb, n


@njit
def rk4_step(x, u, p, h, k1, k2, k3, k4, tmp):
    """Advance ``x`` in place by one classical RK4 step of ``h`` seconds.

    The work arrays are no longer used (kept for callers); the step is :func:`rk4`, the
    kernels' arithmetic exactly.
    """
    x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP] = rk4(
        x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP], u, p, h
    )


@njit(inline="always")
def health(theta, omega, p1, p2, n, p):
    """:func:`plant_health` on the state scalars (packed vector ``p``)."""
    if not (
        math.isfinite(theta)
        and math.isfinite(omega)
        and math.isfinite(p1)
        and math.isfinite(p2)
        and math.isfinite(n)
    ):
        return 1
    v1 = p[V01] + p[DA] * theta
    v2 = p[V02] - p[DA] * theta
    if v1 < MIN_VOLUME_SHARE * p[V01] or v2 < MIN_VOLUME_SHARE * p[V02]:
        return 2
    limit = 10.0 * (p[PTANK] + p[RV_SET] + p[RV_OVER])
    if p1 > limit or p2 > limit or p1 < 0.0 or p2 < 0.0:
        return 3
    return 0


@njit
def plant_health(x, p):
    """0 if the state is usable, else a code: 1 non-finite, 2 chamber crushed, 3 over-pressure."""
    return health(x[THETA], x[OMEGA], x[P1], x[P2], x[PUMP], p)


HEALTH_MESSAGES = {
    1: "a state became NaN or infinite",
    2: "the actuator ran past its mechanical range (a chamber volume collapsed)",
    3: "a chamber pressure left the physical range",
    4: "the controller or observer output became NaN or infinite",
}


def stroke(plant: PlantParams) -> tuple[float, float]:
    """The actuator's angle range ``(lo, hi)`` [rad]: where both chamber volumes stay above
    :data:`MIN_VOLUME_SHARE` of their dead volumes V01/V02 (set by V01, V02 and Da)."""
    return (
        -(1 - MIN_VOLUME_SHARE) * plant.V01 / plant.Da,
        (1 - MIN_VOLUME_SHARE) * plant.V02 / plant.Da,
    )


def initial_state(plant: PlantParams, theta0: float) -> np.ndarray:
    """Rest at ``theta0`` [rad] with the load held: Da·PL = m g r, lower chamber at its preset."""
    pl = plant.load_torque / plant.Da
    low = plant.p_low_initial
    p1, p2 = (low + pl, low) if pl >= 0 else (low, low - pl)
    return np.array([theta0, 0.0, p1, p2, 0.0], dtype=np.float64)
