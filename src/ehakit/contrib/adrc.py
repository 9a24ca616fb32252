"""Linear ADRC for the EHA in two forms, written through the public plug-in interface.

Both read the angle only and treat what their model leaves out as a lumped disturbance
that an extended state observer estimates (:mod:`ehakit.contrib.leso` has the math):

``adrc`` (model-free, only b0 known)
    The EHA as a third-order integrator chain ``y''' = f + b0 u``; the 4-state LESO
    ``leso`` estimates ``[y, y', y'', f]`` and the law cancels f:
    ``u = (r''' + 3wc (r'' - z3) + 3wc² (r' - z2) + wc³ (r - z1) - z4) / b0``.
``adrc-model`` (model-assisted)
    The observer ``leso-model`` predicts with the design model of eqs. (6)-(7)
    (:mod:`ehakit.model`: f1 in the velocity channel, f2 and g2 in the pressure-term
    channel, the state of the ESMO ``[x1, x2, x3, xe]``) and corrects with the same
    bandwidth-parameterised gains; its z4 is only the model's residual. The law cancels
    the model in the pressure-term channel:
    ``u = (nu - f2(z1, z2, z3) - z4) / g2(z1)``, ``nu`` as above with ``y'' ≈ z3 + f1(z2)``.

``r'''`` is the backward difference of the reference acceleration (the step receives r,
r', r''); both observers are current estimators (the law at sample k uses y[k]).

Why the defaults (Table 1 design model, the paper's 20000-count encoder, 1 ms):

* **b0** = g2 at theta = 0 with Table 1: Kb Da Dp / Ja = 67.2 rad/s³ per rad/s.
* **What the model-free form must estimate.** Its f holds the oil spring and the
  leakage: from the pump speed to the velocity the plant has the poles of
  ``s² + Kb Ct s + Kb Da²/Ja`` (Kb Da²/Ja = 25400 1/s²). With the default rig's leakage
  (Ct = 1e-14) that is a lightly damped resonance at 159 rad/s, which omega_o = 400 rad/s
  covers; with Table 1's leakage (``air-friction-rig``, Kb Ct = 794 1/s) the poles are at
  -33 and -761 1/s, beyond what the encoder lets the observer reach.
* **The encoder bounds omega_o.** One count (q = 2π/20000 = 0.31 mrad) jumps the
  correction by L q and the command by ``(wc³ l1 + 3 wc² l2 + 3 wc l3 + l4) q / b0``: 291
  rad/s at (omega_o, wc) = (400, 100), 2450 rad/s at (600, 300), more than the pump
  limit (2000 rad/s on the default rig, 3000 on ``air-friction-rig``). Keeping the jump
  at 10-15 % of the pump limit gives omega_o = 400 rad/s, wc = 100 rad/s.
* **The sample time bounds omega_o.** omega_o Ts = 0.4 at 400 rad/s and 1 ms: the
  discrete poles sit at exp(-0.4) = 0.67, still a smooth (non-deadbeat) observer.
* **The model-assisted form** need not estimate the spring and the leakage (they are in
  f2), so omega_o = 200 rad/s (omega_o Ts = 0.2) suffices. wc = 160 rad/s is where a scan
  on fast-light of ``air-friction-rig`` (omega_o 100-300, wc 120-250) stops improving both
  Me and TV(u): beyond it Me still falls but TV(u) doubles; its one-count jump is 123
  rad/s. It is only as good as its model: with Table 1's leakage on the default rig
  (427x the rig's) it is far worse than with ``model.Ct = 1e-14`` (docs/comparison.md).
  The Euler prediction takes 10 substeps a sample: with f1's slope near zero speed
  (-3840 1/s), one forward-Euler step of x2' = f1(x2) per millisecond has the factor
  1 - 3.84 = -2.84 (0.62 with 10 substeps).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

from ehakit._jit import njit
from ehakit.contrib.leso import chain_predict, correct, discrete_gains, law
from ehakit.control import Controller, Observer, register_controller, register_observer
from ehakit.model import f1, f2, g2
from ehakit.params.spec import spec

#: g2(theta = 0) of Table 1 [rad/s³ per rad/s]: Kb Da Dp / Ja.
B0_TABLE1 = 67.16304992986785
N = 4  # extended states of the third-order EHA
TS_SLOT = 4  # the estimate's slot holding the sample period of the last predict

# ----- observers ---------------------------------------------------------------------------
# settings: leso [omega, b0]; leso-model [omega, substeps]
OMEGA, B0, SUBSTEPS = 0, 1, 1


def leso_correct(o, m, est, y):
    """Correct with y[k]; returns the innovation y - z1 [rad]. Before the first predict
    the period is unknown (slot 4 = 0), but then z1 = y0, so there is nothing to correct."""
    ts = est[TS_SLOT]
    if ts <= 0.0:
        return y - est[0]
    return correct(est, N, discrete_gains(N, o[OMEGA], ts), y)


def leso_predict(o, m, est, y, u, ts):
    """Chain prediction ``z <- Ad z + Bd u`` over one period (model-free)."""
    chain_predict(est, N, o[B0], u, ts)
    est[TS_SLOT] = ts
    return 0.0


def leso_model_predict(o, m, est, y, u, ts):
    """Design-model prediction (model-assisted): ``substeps`` forward-Euler steps of
    x1' = x2, x2' = x3 + f1(x2), x3' = f2(x1, x2, x3) + g2(x1) u + xe, xe' = 0."""
    steps = int(o[SUBSTEPS])
    h = ts / steps
    z1, z2, z3, ze = est[0], est[1], est[2], est[3]
    for _ in range(steps):
        d1 = z2
        d2 = z3 + f1(m, z2)
        d3 = f2(m, z1, z2, z3) + g2(m, z1) * u + ze
        z1 += h * d1
        z2 += h * d2
        z3 += h * d3
    est[0], est[1], est[2] = z1, z2, z3
    est[TS_SLOT] = ts
    return 0.0


@dataclass(frozen=True)
class LESO(Observer):
    """Linear ESO on the integrator chain y''' = f + b0 u (model-free ADRC)."""

    name: ClassVar[str] = "leso"
    estimate_size: ClassVar[int] = 5
    estimate_names: ClassVar[tuple] = ("y", "rate", "accel", "total_disturbance", "ts")
    correct = staticmethod(leso_correct)
    predict = staticmethod(leso_predict)

    omega: float = spec(400.0, 0, 1e5, "rad/s", "observer bandwidth omega_o", lo_open=True)
    b0: float = spec(B0_TABLE1, 0, 1e6, "rad/s³ per rad/s", "input gain b0", lo_open=True)


@dataclass(frozen=True)
class LESOModel(Observer):
    """Linear ESO predicting with the design model f1, f2, g2 (model-assisted ADRC)."""

    name: ClassVar[str] = "leso-model"
    estimate_size: ClassVar[int] = 5
    estimate_names: ClassVar[tuple] = ("x1", "x2", "x3", "xe", "ts")
    correct = staticmethod(leso_correct)
    predict = staticmethod(leso_model_predict)

    omega: float = spec(200.0, 0, 1e5, "rad/s", "observer bandwidth omega_o", lo_open=True)
    substeps: float = spec(10, 1, 1000, "-", "Euler steps per sample", integer=True)


# ----- controllers -------------------------------------------------------------------------
# settings: [u_limit, wc, b0]; memory: previous reference acceleration, started flag
WC, LAW_B0 = 1, 2
RDD_PREV, STARTED = 0, 1


@njit(inline="always")
def _jerk(cs, rdd, ts):
    """Backward difference of the reference acceleration [rad/s³] (0 at the first sample)."""
    jerk = (rdd - cs[RDD_PREV]) / ts if cs[STARTED] > 0.5 else 0.0
    cs[RDD_PREV] = rdd
    cs[STARTED] = 1.0
    return jerk


def adrc_step(c, m, cs, xh, truth, y, r, rd, rdd, ts, v):
    """Model-free law on the LESO's chain estimate [y, y', y'', f]."""
    return law(xh, N, c[WC], c[LAW_B0], r, rd, rdd, _jerk(cs, rdd, ts), c[0])


def adrc_model_step(c, m, cs, xh, truth, y, r, rd, rdd, ts, v):
    """Model-assisted law on the model-ESO's [x1, x2, x3, xe]."""
    wc = c[WC]
    jerk = _jerk(cs, rdd, ts)
    acc = xh[2] + f1(m, xh[1])
    nu = (jerk + 3.0 * wc * (rdd - acc) + 3.0 * wc * wc * (rd - xh[1])
          + wc * wc * wc * (r - xh[0]))  # fmt: skip
    u = (nu - f2(m, xh[0], xh[1], xh[2]) - xh[3]) / g2(m, xh[0])
    lim = c[0]
    return min(max(u, -lim), lim)


def _gain_space(wc: float, omega: float, extra=()):
    from ehakit.params.search import Gain, around

    return (
        around("wc", wc, 1, "rad/s", "a decade either side of the default"),
        Gain("observer.omega", 0.25 * omega, 4.0 * omega, "rad/s",
             "x4 either side of the default (sample time and encoder bound it)"),
        *extra,
    )  # fmt: skip


@dataclass(frozen=True)
class ADRC(Controller):
    """Linear ADRC, model-free: a LESO on y''' = f + b0 u (only b0 known)."""

    name: ClassVar[str] = "adrc"
    memory_size: ClassVar[int] = 2
    uses_observer: ClassVar[str | None] = "leso"
    linearizable: ClassVar[bool] = False
    not_linearizable: ClassVar[str] = (
        "the analysis linearises the ESMO-based loop; the LESO's loop is not modelled there"
    )
    step = staticmethod(adrc_step)

    observer: Observer | None = field(default_factory=LESO)
    wc: float = spec(100.0, 0, 1e5, "rad/s", "controller bandwidth omega_c", lo_open=True)

    def values(self) -> list[float]:
        """wc, then the observer's b0 (the law divides by it)."""
        return [self.wc, self.observer.b0]

    @classmethod
    def search_space(cls):
        """wc a decade either side, omega_o x4, b0 ±50 %."""
        from ehakit.params.search import Gain

        return _gain_space(100.0, 400.0, (
            Gain("observer.b0", 0.5 * B0_TABLE1, 1.5 * B0_TABLE1, "rad/s³ per rad/s",
                 "±50 % of Table 1's g2 at theta = 0"),
        ))  # fmt: skip


@dataclass(frozen=True)
class ADRCModel(Controller):
    """Linear ADRC, model-assisted: the design model's f1, f2, g2 inside the ESO."""

    name: ClassVar[str] = "adrc-model"
    memory_size: ClassVar[int] = 2
    uses_observer: ClassVar[str | None] = "leso-model"
    linearizable: ClassVar[bool] = False
    not_linearizable: ClassVar[str] = ADRC.not_linearizable
    step = staticmethod(adrc_model_step)

    observer: Observer | None = field(default_factory=LESOModel)
    wc: float = spec(160.0, 0, 1e5, "rad/s", "controller bandwidth omega_c", lo_open=True)

    def values(self) -> list[float]:
        """wc (the law divides by the model's g2, not by a b0)."""
        return [self.wc]

    @classmethod
    def search_space(cls):
        """wc a decade either side, omega_o x4."""
        return _gain_space(160.0, 200.0)


for _obs in (LESO, LESOModel):
    register_observer(_obs)
for _ctrl in (ADRC, ADRCModel):
    register_controller(_ctrl)
