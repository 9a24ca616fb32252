"""The sampled closed loop linearised by finite differences of the map ehakit actually runs.

One sample of the loop (:mod:`ehakit.analysis.loop`) is ``z[k+1] = F(z[k], k)``: encoder,
``control_sample`` (ESMO injection, control law with its Euler DSC filters, ESMO
propagation with its Euler substeps), zero-order hold, the plant's RK4 substeps. Central
differences of F about a state give the discrete-time Jacobian Φ (dt = Ts), with no
continuous-time model and no discretisation formula in between: sample-and-hold, the
observer's Euler steps and the DSC filters' Euler steps are all inside F.

The loop is also split at the plant input (the command u reaching the driver):

    plant G:       x[k+1] = Ap x[k] + Bp u[k],     y[k] = Cp x[k]        (y: the angle)
    controller K:  q[k+1] = Ac q[k] + Bc y[k],     u[k] = Cc q[k] + Dc y[k]

so that Φ = [[Ap + Bp Dc Cp, Bp Cc], [Bc Cp, Ac]] and the loop gain broken at the plant
input is Lu = -K G (negative-feedback convention: the loop is stable iff 1 + Lu is).
The reference enters only as a known time signal; the linearisation is about the state
the loop has at sample k (frozen in time for the eigenvalues and margins).

Excluded on purpose: encoder quantisation and noise (no derivative); the driver deadband
and saturation are inside F but have slope 1 away from their corners. The STW baseline is
not differentiable at zero error (|e|^½ sign e) and is refused.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ehakit.analysis.loop import LoopMap, LoopState, controller_advance, plant_advance
from ehakit.plant import THETA

REL_STEP = 1e-4
# Eigenvalues closer to 1 than this, per second of sample time, are reported as "slow"
# (the trapped mean pressure of the closed chambers; see Linearization.slow_modes).
SLOW_RATE = 0.05  # 1/s


def require_control():
    """Import python-control, or raise with the install hint."""
    try:
        import control
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError(
            "python-control is needed for StateSpace export and margins: "
            "pip install 'control>=0.10' (or ehakit[bench])"
        ) from exc
    return control


def _check_differentiable(loop: LoopMap) -> None:
    cls = loop.controller_class
    if not cls.linearizable:
        raise ValueError(
            f"the {cls.name.upper()} controller cannot be linearised: "
            f"{cls.not_linearizable or 'its class declares linearizable = False'}"
        )


def _central(fun, z0: np.ndarray, steps: np.ndarray) -> np.ndarray:
    cols = []
    for i, h in enumerate(steps):
        zp = z0.copy()
        zm = z0.copy()
        zp[i] += h
        zm[i] -= h
        cols.append((fun(zp) - fun(zm)) / (2.0 * h))
    return np.array(cols).T


def jacobian(loop: LoopMap, state: LoopState, rel_step: float = REL_STEP) -> np.ndarray:
    """Φ = ∂F/∂z at ``state`` (sample ``state.k``), by central differences.

    Step of coordinate i: ``rel_step`` times its typical magnitude (LoopMap.typical_scale).
    """
    _check_differentiable(loop)
    z0 = loop.pack(state)
    return _central(lambda z: loop.step(z, state), z0, rel_step * loop.typical_scale())


def _controller_parts(loop: LoopMap, state: LoopState):
    """Functions of (q, y) -> (q', u) for the controller and (x, u) -> x' for the plant."""
    n = loop.n_plant
    plant_slots = list(loop.plant_slots)

    def ctrl(qy: np.ndarray) -> np.ndarray:
        z = np.concatenate([loop.pack(state)[:n], qy[:-1]])
        s = loop.unpack(z, state)
        u = controller_advance(
            *loop.parts,
            loop.controller,
            loop.model,
            loop.observer,
            loop.reference,
            s.cs,
            s.xh,
            s.queue,
            s.x,
            float(qy[-1]),
            state.k,
            loop.sample_time,
        )
        return np.concatenate([loop.pack(s)[n:], [u]])

    def plant(xu: np.ndarray) -> np.ndarray:
        x = state.x.copy()
        x[plant_slots] = xu[:-1]
        plant_advance(
            loop.plant, x, float(xu[-1]), loop.sample_time, loop.substeps, loop.ideal_motor
        )
        return x[plant_slots]

    return ctrl, plant


def operating_input(loop: LoopMap, state: LoopState) -> tuple[float, float]:
    """(y, u) at ``state``: the measured angle [rad] and the command reaching the driver
    this sample [rad/s]."""
    ctrl, _ = _controller_parts(loop, state)
    y = float(state.x[THETA])
    q = loop.pack(state)[loop.n_plant :]
    return y, float(ctrl(np.append(q, y))[-1])


@dataclass(frozen=True)
class Linearization:
    """The loop linearised at one sample.

    ``Phi`` is ∂z[k+1]/∂z[k] in the coordinates ``names`` (SI units); ``Ap, Bp, Cp`` the
    plant and ``Ac, Bc, Cc, Dc`` the controller (see the module docstring); ``scale`` the
    typical magnitude per coordinate. ``t`` [s], ``ts`` [s]; ``z`` the operating point;
    ``y0`` [rad], ``u0`` [rad/s] the angle and command there. ``monitor_only`` is True for
    the baselines, whose ESMO runs beside the loop without feeding the command: Φ is then
    block-triangular and :attr:`loop_radius` leaves the ESMO block out.
    """

    t: float
    ts: float
    names: tuple[str, ...]
    z: np.ndarray
    y0: float
    u0: float
    Phi: np.ndarray
    Ap: np.ndarray
    Bp: np.ndarray
    Cp: np.ndarray
    Ac: np.ndarray
    Bc: np.ndarray
    Cc: np.ndarray
    Dc: np.ndarray
    scale: np.ndarray
    monitor_only: bool = False

    @property
    def eigenvalues(self) -> np.ndarray:
        """Discrete-time eigenvalues of Φ, largest modulus first."""
        ev = np.linalg.eigvals(self.Phi)
        return ev[np.argsort(-np.abs(ev))]

    def _slow_mask(self) -> np.ndarray:
        ev = self.eigenvalues
        return np.abs(ev - 1.0) < SLOW_RATE * self.ts

    @property
    def slow_modes(self) -> np.ndarray:
        """Eigenvalues within SLOW_RATE·Ts of 1 (time constants beyond 20 s).

        On a rig with leak-only closed valves this is the mean pressure of the two chambers,
        trapped by V1..V6 (the sum P1 + P2 moves only through valve leakage): marginal,
        neither controlled nor observed through the angle. Reported, not used for the verdict.
        """
        return self.eigenvalues[self._slow_mask()]

    @property
    def spectral_radius(self) -> float:
        """Largest |eigenvalue| of Φ excluding :attr:`slow_modes` (< 1: stable)."""
        ev = self.eigenvalues[~self._slow_mask()]
        return float(np.abs(ev).max()) if ev.size else 0.0

    @property
    def loop_radius(self) -> float:
        """Spectral radius of the feedback loop proper (slow modes excluded): for ESMOBC the
        same as :attr:`spectral_radius`; for a baseline without its monitoring ESMO."""
        if not self.monitor_only:
            return self.spectral_radius
        keep = [i for i, n in enumerate(self.names) if not n.startswith("xh")]
        ev = np.linalg.eigvals(self.Phi[np.ix_(keep, keep)])
        ev = ev[np.abs(ev - 1.0) >= SLOW_RATE * self.ts]
        return float(np.abs(ev).max()) if ev.size else 0.0

    @property
    def spectral_radius_all(self) -> float:
        """Largest |eigenvalue| of Φ including the slow modes."""
        return float(np.abs(self.eigenvalues).max())

    def composed_phi(self) -> np.ndarray:
        """Φ rebuilt from the plant and controller parts (equals ``Phi`` up to differencing)."""
        top = np.hstack([self.Ap + self.Bp @ self.Dc @ self.Cp, self.Bp @ self.Cc])
        bottom = np.hstack([self.Bc @ self.Cp, self.Ac])
        return np.vstack([top, bottom])

    # ----- python-control export ---------------------------------------------------------
    def _scaled(self):
        n = self.Ap.shape[0]
        tp, tc = self.scale[:n], self.scale[n:]
        Ap = self.Ap * tp[None, :] / tp[:, None]
        Bp = self.Bp / tp[:, None]
        Cp = self.Cp * tp[None, :]
        Ac = self.Ac * tc[None, :] / tc[:, None]
        Bc = self.Bc / tc[:, None]
        Cc = self.Cc * tc[None, :]
        return Ap, Bp, Cp, Ac, Bc, Cc

    def plant_ss(self, scaled: bool = False):
        """Plant u [rad/s] -> y [rad] as ``control.StateSpace`` (dt = Ts).

        ``scaled`` uses states divided by their typical magnitude (better conditioned).
        """
        ct = require_control()
        if scaled:
            Ap, Bp, Cp, *_ = self._scaled()
        else:
            Ap, Bp, Cp = self.Ap, self.Bp, self.Cp
        return ct.ss(
            Ap,
            Bp,
            Cp,
            np.zeros((1, 1)),
            self.ts,
            inputs="u",
            outputs="y",
            states=list(self.names[: self.Ap.shape[0]]),
            name="plant",
        )

    def controller_ss(self, scaled: bool = False):
        """Controller y [rad] -> u [rad/s] as ``control.StateSpace`` (dt = Ts), u = K y."""
        ct = require_control()
        if scaled:
            *_, Ac, Bc, Cc = self._scaled()
        else:
            Ac, Bc, Cc = self.Ac, self.Bc, self.Cc
        return ct.ss(
            Ac,
            Bc,
            Cc,
            self.Dc,
            self.ts,
            inputs="y",
            outputs="u",
            states=list(self.names[self.Ap.shape[0] :]),
            name="controller",
        )

    def loop_ss(self, scaled: bool = True):
        """Loop gain broken at the plant input, Lu = -K G, as ``control.StateSpace``."""
        ct = require_control()
        G = self.plant_ss(scaled)
        K = self.controller_ss(scaled)
        Lu = ct.series(G, -K)
        return ct.ss(Lu.A, Lu.B, Lu.C, Lu.D, self.ts, name="loop at plant input")

    def closed_loop_ss(self, scaled: bool = False):
        """Closed loop, input: additive disturbance at the plant input [rad/s], output: the
        angle [rad]; A = Φ. ``control.StateSpace`` with dt = Ts."""
        ct = require_control()
        Bd = np.vstack([self.Bp, np.zeros((self.Ac.shape[0], 1))])
        Cy = np.hstack([self.Cp, np.zeros((1, self.Ac.shape[0]))])
        A = self.Phi
        if scaled:
            T = self.scale
            A = A * T[None, :] / T[:, None]
            Bd = Bd / T[:, None]
            Cy = Cy * T[None, :]
        return ct.ss(
            A,
            Bd,
            Cy,
            np.zeros((1, 1)),
            self.ts,
            inputs="d_u",
            outputs="y",
            states=list(self.names),
            name="closed loop",
        )


def linearize_at(
    loop: LoopMap, state: LoopState, rel_step: float = REL_STEP, split: bool = True
) -> Linearization:
    """Linearise ``loop`` at ``state``: Φ and (``split``) the plant/controller parts.

    ``split=False`` computes Φ only (cheaper; the part matrices are then empty).
    """
    _check_differentiable(loop)
    Phi = jacobian(loop, state, rel_step)
    scale = loop.typical_scale()
    n = loop.n_plant
    if not split:
        e = np.zeros((0, 0))
        return Linearization(
            t=state.k * loop.sample_time, ts=loop.sample_time, names=loop.names,
            z=loop.pack(state), y0=float(state.x[THETA]), u0=math.nan, Phi=Phi,
            Ap=e, Bp=e, Cp=e, Ac=e, Bc=e, Cc=e, Dc=e, scale=scale,
            monitor_only=loop.controller_class.uses_observer is None,
        )  # fmt: skip
    ctrl, plant = _controller_parts(loop, state)
    y0, u0 = operating_input(loop, state)
    z = loop.pack(state)
    q0 = z[n:]
    Jc = _central(ctrl, np.append(q0, y0), rel_step * np.append(scale[n:], 1e-2))
    Jp = _central(plant, np.append(z[:n], u0), rel_step * np.append(scale[:n], 10.0))
    nq = q0.size
    Cp = np.zeros((1, n))
    Cp[0, 0] = 1.0  # y = theta (ideal encoder)
    return Linearization(
        t=state.k * loop.sample_time,
        ts=loop.sample_time,
        names=loop.names,
        z=z,
        y0=y0,
        u0=u0,
        Phi=Phi,
        Ap=Jp[:, :n],
        Bp=Jp[:, n:],
        Cp=Cp,
        Ac=Jc[:nq, :nq],
        Bc=Jc[:nq, nq:],
        Cc=Jc[nq:, :nq],
        Dc=Jc[nq:, nq:],
        scale=scale,
        monitor_only=loop.controller_class.uses_observer is None,
    )


# ----- margins ----------------------------------------------------------------------------
def loop_frequency_response(lin: Linearization, w: np.ndarray) -> np.ndarray:
    """Lu(e^{jωTs}) = -K G at the angular frequencies ``w`` [rad/s] (complex, [-])."""
    Ap, Bp, Cp, Ac, Bc, Cc = lin._scaled()
    zs = np.exp(1j * np.asarray(w, dtype=float) * lin.ts)
    n, q = Ap.shape[0], Ac.shape[0]
    Ip, Ic = np.eye(n), np.eye(q)
    g = np.array([(Cp @ np.linalg.solve(z * Ip - Ap, Bp))[0, 0] for z in zs])
    k = np.array([(Cc @ np.linalg.solve(z * Ic - Ac, Bc))[0, 0] for z in zs]) + lin.Dc[0, 0]
    return -k * g


def default_frequencies(ts: float, n: int = 4000) -> np.ndarray:
    """Log grid from 1e-2 rad/s to just below the Nyquist frequency π/Ts [rad/s]."""
    return np.geomspace(1e-2, 0.999 * math.pi / ts, n)


@dataclass(frozen=True)
class Margins:
    """Stability margins of Lu = -K G at the plant input (meaningful only if the closed
    loop is stable: ``closed_loop_stable``).

    ``gain_margin`` [-]: smallest factor > 1 on the loop gain that reaches -1 (inf if
    none), also in dB; ``gain_margin_low`` [-]: largest factor < 1 that does (0 if none:
    lowering the gain never destabilises); ``phase_margin`` [deg] at the gain crossover
    with the smallest margin, ``w_gain`` [rad/s] there; ``w_phase`` [rad/s] where the upper
    gain margin is taken; ``stability_margin`` [-] = min |1 + Lu| (the distance of the
    Nyquist curve from -1). ``phase_crossings`` lists every (w [rad/s], gain margin [-])
    where the curve crosses the negative real axis, ``gain_crossings`` every (w [rad/s],
    phase margin [deg]) where |Lu| = 1. All from python-control's ``stability_margins`` on
    the frequency response over :func:`default_frequencies` (docs/reliability.md says why
    not on the state space).
    """

    gain_margin: float
    gain_margin_db: float
    gain_margin_low: float
    phase_margin: float
    stability_margin: float
    w_phase: float
    w_gain: float
    closed_loop_stable: bool
    phase_crossings: tuple[tuple[float, float], ...] = ()
    gain_crossings: tuple[tuple[float, float], ...] = ()


def margins(lin: Linearization, w: np.ndarray | None = None) -> Margins:
    """Margins of ``lin``'s loop at the plant input from its frequency response.

    The frequency response Lu(e^{jωTs}) is exact (it equals ``loop_ss()``'s to 1e-13);
    python-control's ``stability_margins`` then finds every crossing on it. On the state
    space itself that routine fails for these loops: they hold integrators at z = 1 and a
    nearly cancelled pole-zero pair next to them, its polynomial method loses the digits,
    and its fallback grid reports crossings where |1 + Lu| is 1000 (PID sliding point of
    the default rig: gain margin 0.98 and phase margin -97 deg, which the closed-loop
    eigenvalues under gain and phase perturbation refute; they confirm 254.9 and 87 deg).
    """
    import warnings

    ct = require_control()
    w = default_frequencies(lin.ts) if w is None else np.asarray(w, dtype=float)
    L = loop_frequency_response(lin, w)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gms, pms, sms, wpcs, wgcs, _ = ct.stability_margins(
            ct.frd(L, w, dt=lin.ts), returnall=True
        )
    phase_x = tuple((float(x), float(g)) for g, x in zip(gms, wpcs, strict=True))
    gain_x = tuple((float(x), float(p)) for p, x in zip(pms, wgcs, strict=True))
    up = [(g, x) for x, g in phase_x if g > 1]
    low = [(g, x) for x, g in phase_x if g < 1]
    gm, wpc = min(up) if up else (math.inf, math.nan)
    gml = max(low)[0] if low else 0.0
    pm, wgc = min(((p, x) for x, p in gain_x), key=lambda t: abs(t[0]), default=(math.inf,
                                                                                   math.nan))
    sm = float(np.min(sms)) if len(sms) else float(np.min(np.abs(1.0 + L)))
    return Margins(
        gain_margin=float(gm),
        gain_margin_db=float(20 * math.log10(gm)) if math.isfinite(gm) else math.inf,
        gain_margin_low=float(gml),
        phase_margin=float(pm),
        stability_margin=sm,
        w_phase=float(wpc),
        w_gain=float(wgc),
        closed_loop_stable=lin.spectral_radius < 1.0,
        phase_crossings=phase_x,
        gain_crossings=gain_x,
    )


def perturbed_radius(lin: Linearization, gain: complex = 1.0) -> float:
    """Spectral radius of the closed loop 1 + gain·Lu = 0 built from ``loop_ss()``.

    ``gain`` = k (real) tests a gain margin, e^{-jφ} a phase margin φ: the loop is
    stable under the perturbation iff the radius is < 1 (the slow mode of the position
    drift sits at 0.99999 and does not move). The check that decides between margin
    routines.
    """
    L = lin.loop_ss()
    A, B, C, D = L.A, L.B, L.C, L.D
    Acl = A - B @ (gain * C / (1 + gain * D[0, 0]))
    return float(np.abs(np.linalg.eigvals(Acl)).max())
