"""Figures of the analysis (matplotlib, imported lazily). Each returns its Figure."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ehakit.analysis.boundary_layer import REDUCED, continuous_poles, discrete_poles
from ehakit.analysis.linearize import default_frequencies, loop_frequency_response


def _plt():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "module://matplotlib_inline.backend_inline"):
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def theorem1_figure(report):
    """Γ_ESMO(ω), Π_ESMO(ω) and the ultimate bounds against ω (log axes)."""
    plt = _plt()
    th = report.theorem1
    w = th.omega
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    ax = axes[0]
    pos = th.Gamma > 0
    ax.loglog(w[pos], th.Gamma[pos], label="Γ > 0")
    ax.loglog(w[~pos], -th.Gamma[~pos], "--", label="-Γ (Γ < 0)")
    ax.axvline(report.controller.observer.omega, color="k", lw=0.8, ls=":", label="ω in use")
    for lo, _hi in th.omega_positive:
        ax.axvline(lo, color="C2", lw=0.8, label=f"Γ > 0 from {lo:.3g}")
    ax.set_xlabel("ω [rad/s]")
    ax.set_ylabel("|Γ_ESMO| [1/s]")
    ax.set_title(f"Γ_ESMO (Q = I·{th.Q[0, 0]:g})")
    ax.legend(fontsize=7)
    ax = axes[1]
    ax.loglog(w, th.Pi)
    ax.set_xlabel("ω [rad/s]")
    ax.set_ylabel("Π_ESMO [(rad/s)²/s]")
    ax.set_title(f"Π_ESMO (δ1 = {th.delta1:.3g}, γ2 = {th.gamma2:.3g})")
    ax = axes[2]
    ok = np.isfinite(th.bound_eps)
    if ok.any():
        ax.loglog(w[ok], th.bound_V[ok], label="Π/Γ (V)")
        ax.loglog(w[ok], th.bound_x2[ok], label="|x~2| [rad/s]")
        ax.loglog(w[ok], th.bound_x3[ok], label="|x~3| [rad/s²]")
        ax.loglog(w[ok], th.bound_xe[ok], label="|x~e| [rad/s³]")
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "Γ ≤ 0 on the whole grid", ha="center", transform=ax.transAxes)
    ax.set_xlabel("ω [rad/s]")
    ax.set_title("ultimate bounds (where Γ > 0)")
    fig.tight_layout()
    return fig


def boundary_layer_figure(report):
    """Observer error poles: continuous (s-plane) and discrete (z-plane) against L."""
    plt = _plt()
    bl = report.boundary_layer
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    Ls = np.geomspace(0.5 * bl.L_min_reduced, 20 * bl.L, 60)
    for slopes, colour, label in ((REDUCED, "C0", "reduced"), (bl.rest, "C1", "standstill")):
        s = np.array([continuous_poles(bl.omega, L, slopes) for L in Ls])
        z = np.array([discrete_poles(bl.omega, L, bl.ts, bl.substeps, slopes) for L in Ls])
        axes[0].plot(s.real.ravel(), s.imag.ravel(), ".", ms=2, color=colour, label=label)
        axes[1].plot(z.real.ravel(), z.imag.ravel(), ".", ms=2, color=colour, label=label)
    for ax, poles in ((axes[0], bl.poles_reduced), (axes[1], bl.zpoles_reduced)):
        ax.plot(np.real(poles), np.imag(poles), "kx", ms=8, label=f"L = {bl.L:g}")
    axes[0].axvline(0, color="k", lw=0.5)
    axes[0].set_xscale("symlog", linthresh=10)
    axes[0].set_xlabel("Re s [1/s]")
    axes[0].set_ylabel("Im s [1/s]")
    axes[0].set_title(f"continuous poles, L = {Ls[0]:.3g}..{Ls[-1]:.3g} 1/s")
    t = np.linspace(0, 2 * math.pi, 400)
    axes[1].plot(np.cos(t), np.sin(t), "k", lw=0.5)
    axes[1].set_aspect("equal")
    axes[1].set_xlim(-1.6, 1.6)
    axes[1].set_ylim(-1.2, 1.2)
    axes[1].set_xlabel("Re z")
    axes[1].set_title(f"discrete update, Ts = {bl.ts * 1e3:g} ms, {bl.substeps} substeps")
    for ax in axes:
        ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


def _points_with_margins(report):
    return [p for p in report.points if p.margins is not None and p.linearization.Ap.size]


def bode_figure(report, max_lines: int = 8):
    """Bode plot of the loop at the plant input for up to ``max_lines`` points."""
    plt = _plt()
    pts = _points_with_margins(report)
    fig, (am, ap) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    step = max(1, len(pts) // max_lines)
    for p in pts[::step]:
        lin = p.linearization
        w = default_frequencies(lin.ts, 1500)
        L = loop_frequency_response(lin, w)
        label = f"{p.scenario} t={p.t:.2f}s v={p.rate:+.2f}"
        with np.errstate(divide="ignore"):  # |L| = 0 (a loop with no gain) is a gap
            am.semilogx(w, 20 * np.log10(np.abs(L)), lw=1, label=label)
        ph = np.degrees(np.unwrap(np.angle(L)))
        ph -= 360.0 * math.ceil((ph[0] - 90.0) / 360.0)  # start in (-270, 90] deg
        ap.semilogx(w, ph, lw=1)
    am.axhline(0, color="k", lw=0.5)
    ap.axhline(-180, color="k", lw=0.5)
    am.set_ylabel("|Lu| [dB]")
    ap.set_ylabel("arg Lu [deg]")
    ap.set_xlabel("ω [rad/s]")
    am.set_title("loop gain at the plant input, Lu = -K G")
    am.legend(fontsize=6)
    fig.tight_layout()
    return fig


def nyquist_figure(report, max_lines: int = 8):
    """Nyquist curves (near -1) of the loop at the plant input."""
    plt = _plt()
    pts = _points_with_margins(report)
    fig, ax = plt.subplots(figsize=(6, 6))
    step = max(1, len(pts) // max_lines)
    for p in pts[::step]:
        lin = p.linearization
        L = loop_frequency_response(lin, default_frequencies(lin.ts, 3000))
        (line,) = ax.plot(L.real, L.imag, lw=1, label=f"{p.scenario} v={p.rate:+.2f}")
        ax.plot(L.real, -L.imag, lw=0.5, color=line.get_color(), alpha=0.4)
    ax.plot([-1], [0], "r+", ms=12)
    t = np.linspace(0, 2 * math.pi, 200)
    ax.plot(np.cos(t), np.sin(t), "k:", lw=0.5)
    ax.set_xlim(-3, 1)
    ax.set_ylim(-2, 2)
    ax.set_aspect("equal")
    ax.set_xlabel("Re Lu")
    ax.set_ylabel("Im Lu")
    ax.set_title("Nyquist at the plant input (zoom on -1)")
    ax.legend(fontsize=6)
    fig.tight_layout()
    return fig


def eigenvalue_figure(report):
    """Discrete closed-loop eigenvalues of every point (unit circle drawn), and the loop
    radius of steady sliding against the sliding speed."""
    plt = _plt()
    fig, (az, ar) = plt.subplots(1, 2, figsize=(11, 4.5))
    t = np.linspace(0, 2 * math.pi, 400)
    az.plot(np.cos(t), np.sin(t), "k", lw=0.5)
    names = sorted({p.scenario for p in report.points})
    for i, name in enumerate(names):
        pts = [p for p in report.points if p.scenario == name]
        ev = np.concatenate([p.linearization.eigenvalues for p in pts])
        az.plot(ev.real, ev.imag, ".", color=f"C{i}", ms=4, label=name)
        ar.plot(
            [p.rate for p in pts],
            [p.loop_radius for p in pts],
            "o",
            color=f"C{i}",
            label=f"{name} points",
        )
    for j, scan in enumerate(report.speed_scans):
        ar.plot(
            scan.rate,
            scan.loop_radius,
            "-",
            color=f"C{len(names) + j}",
            lw=1,
            label=f"scan {math.degrees(scan.angle):.0f}°, {scan.load_mass:g} kg",
        )
    az.set_xlim(0.85, 1.12)
    az.set_ylim(-0.3, 0.3)
    az.set_xlabel("Re z")
    az.set_ylabel("Im z")
    az.set_title("closed-loop eigenvalues near z = 1")
    az.legend(fontsize=7)
    ar.axhline(1, color="k", lw=0.5)
    ar.set_xscale("symlog", linthresh=1e-2)
    ar.set_xlabel("sliding speed [rad/s]")
    ar.set_ylabel("loop spectral radius")
    ar.set_title("stability of steady sliding (> 1: stick-slip)")
    ar.legend(fontsize=7)
    fig.tight_layout()
    return fig


def sweep_figure(report):
    """Spectral radius against the sampling time for each sweep."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4))
    for s in report.sweeps:
        ax.loglog(
            s.ts * 1e3,
            s.loop_radius,
            "o-",
            ms=3,
            label=f"{math.degrees(s.angle):.0f}° v={s.rate:+.2f} m={s.load_mass:g}",
        )
    ax.axhline(1, color="k", lw=0.5)
    ax.axvline(report.sample_time * 1e3, color="k", ls=":", lw=0.8)
    ax.set_xlabel("Ts [ms]")
    ax.set_ylabel("loop spectral radius")
    ax.set_title("sampling-time sweep (ESMO substeps fixed)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    return fig


FIGURES = {
    "theorem1": theorem1_figure,
    "boundary-layer": boundary_layer_figure,
    "eigenvalues": eigenvalue_figure,
    "bode": bode_figure,
    "nyquist": nyquist_figure,
    "ts-sweep": sweep_figure,
}


def write_figures(report, out: str | Path, fmt: str = "png") -> list[Path]:
    """Write every figure of :data:`FIGURES` into ``out``; return the paths."""
    from ehakit.outdir import atomic_path
    from ehakit.render import save_png

    _plt()  # the non-interactive backend, before any figure
    out = Path(out)
    paths = []
    for name, make in FIGURES.items():
        if name in ("bode", "nyquist", "eigenvalues") and not _points_with_margins(report):
            continue
        if name == "ts-sweep" and not report.sweeps:
            continue
        path = out / f"{name}.{fmt}"
        with atomic_path(path) as tmp:  # recorded by the output folder, then renamed
            save_png(make(report), tmp)
        paths.append(path)
    return paths
