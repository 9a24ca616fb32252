"""Figures of a Monte Carlo study (PNG, made without pyplot's global state).

- ``distribution-<scenario>.png``: one panel per index, a step histogram per controller
  (log-spaced bins when an index spans more than a decade) and the divergence rate;
  ``distribution-<scenario>-logcount.png`` is the same with a logarithmic count axis, so
  that a tail of a few runs stays visible next to a peak of thousands.
- ``sensitivity-<scenario>.png``: the ``worst_by`` index against each sampled parameter,
  one colour per controller, diverged runs as red crosses along the top, Spearman's rho in
  each panel title. At most :data:`MAX_SCATTER` runs per controller are drawn (every k-th
  run, so the subsample is deterministic).
- ``worst-<controller>-<scenario>.png``: the worst run replayed: angle and reference
  [deg], tracking error [deg] and pump command [rad/s] against time [s].
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from ehakit.metrics import INDEX_UNITS, INDEXES
from ehakit.study.design import Study
from ehakit.study.store import StudyFolder
from ehakit.study.summary import varying_columns
from ehakit.study.worst import WorstRun

MAX_SCATTER = 4000


def save_png(fig: Figure, path: Path) -> Path:
    """Lay out and write ``fig`` to ``path`` as PNG via an atomic rename."""
    from ehakit.outdir import atomic_path

    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    return path


def _wide(values: np.ndarray) -> bool:
    positive = values[values > 0]
    return positive.size == values.size and values.size > 1 and positive.max() > 10 * positive.min()


def distribution_figures(folder: StudyFolder, study: Study, summary: dict, out: Path) -> list[Path]:
    """Two distribution figures per scenario, linear and log counts (module docstring)."""
    cols = ["controller", "scenario", "diverged", *INDEXES]
    frame = folder.read(cols)
    paths = []
    for scen, log_counts in itertools.product(study.scenarios, (False, True)):
        part = frame[frame["scenario"] == scen.name]
        fig = Figure(figsize=(14, 6.5))
        axes = fig.subplots(2, 4).ravel()
        for ax, name in zip(axes, INDEXES, strict=False):
            finite = part.loc[~part["diverged"], name].to_numpy(float)
            finite = finite[np.isfinite(finite)]
            if finite.size == 0:
                ax.set_title(f"{name}: no finished run")
                continue
            log = _wide(finite)
            lo, hi = finite.min(), finite.max()
            if hi <= lo:
                hi = lo + (abs(lo) or 1.0) * 1e-6
            bins = np.geomspace(lo, hi, 41) if log else np.linspace(lo, hi, 41)
            for ctrl in study.controllers:
                v = part.loc[(part["controller"] == ctrl.name) & ~part["diverged"], name]
                v = v.to_numpy(float)
                v = v[np.isfinite(v)]
                if v.size:
                    ax.hist(v, bins=bins, histtype="step", lw=1.3, label=ctrl.name)
            if log:
                ax.set_xscale("log")
                ax.xaxis.set_minor_formatter(NullFormatter())  # minor labels would overlap
            if log_counts:
                ax.set_yscale("log")
                ax.set_ylim(bottom=0.7)  # one run stays visible
            ax.set_xlabel(f"{name} [{INDEX_UNITS[name]}]")
            ax.set_ylabel("runs (log scale)" if log_counts else "runs")
        ax = axes[len(INDEXES)]
        rates = {
            g["controller"]: 100 * (g["divergence_rate"] or 0.0)
            for g in summary["groups"]
            if g["scenario"] == scen.name
        }
        bars = ax.bar(list(rates), list(rates.values()), color="tab:red")
        ax.bar_label(bars, fmt="%.2f %%")
        ax.set_ylim(0, max(5.0, 1.25 * max(rates.values(), default=0.0)))
        ax.set_ylabel("diverged [%]")
        ax.set_title("divergence rate")
        axes[0].legend(loc="best", fontsize=8)
        counts = ", log count axis" if log_counts else ""
        fig.suptitle(f"{study.name}: {scen.name}, distribution over {len(part)} runs{counts}")
        stem = f"distribution-{scen.name}{'-logcount' if log_counts else ''}"
        paths.append(save_png(fig, out / f"{stem}.png"))
    return paths


def sensitivity_figures(folder: StudyFolder, study: Study, summary: dict, out: Path) -> list[Path]:
    """One figure per scenario: ``worst_by`` against each sampled parameter."""
    params = varying_columns(study)
    if not params:
        return []
    metric = study.worst_by
    frame = folder.read(["run", "controller", "scenario", "diverged", metric, *params])
    rho = {(g["controller"], g["scenario"]): g["sensitivity"] for g in summary["groups"]}
    paths = []
    for scen in study.scenarios:
        n = len(params)
        ncol = min(n, 3)
        nrow = -(-n // ncol)
        fig = Figure(figsize=(4.6 * ncol, 3.4 * nrow))
        axes = np.atleast_1d(fig.subplots(nrow, ncol)).ravel()
        part = frame[frame["scenario"] == scen.name]
        ok = part.loc[~part["diverged"], metric].to_numpy(float)
        log = ok.size > 0 and _wide(ok[np.isfinite(ok)])
        top = np.nanmax(ok) if ok.size else 1.0
        for ax, param in zip(axes, params, strict=False):
            titles = []
            for ctrl in study.controllers:
                sub = part[part["controller"] == ctrl.name]
                step = max(1, len(sub) // MAX_SCATTER)
                sub = sub.iloc[::step]
                good = sub[~sub["diverged"]]
                ax.scatter(good[param], good[metric], s=4, alpha=0.5, label=ctrl.name)
                bad = sub[sub["diverged"]]
                if len(bad):
                    ax.scatter(bad[param], np.full(len(bad), top), marker="x", c="tab:red", s=12)
                r = rho.get((ctrl.name, scen.name), {}).get(param)
                titles.append(f"{ctrl.name} ρ={r:+.2f}" if r is not None else f"{ctrl.name} ρ=-")
            if log:
                ax.set_yscale("log")
            ax.set_xlabel(param)
            ax.set_ylabel(f"{metric} [{INDEX_UNITS[metric]}]")
            ax.set_title(", ".join(titles), fontsize=9)
        for ax in axes[n:]:
            ax.set_visible(False)
        axes[0].legend(loc="best", fontsize=8, markerscale=3)
        fig.suptitle(f"{study.name}: {scen.name}, {metric} against each sampled parameter")
        paths.append(save_png(fig, out / f"sensitivity-{scen.name}.png"))
    return paths


def _reason(w: WorstRun) -> str:
    reason = w.row.get("reason")
    return reason if isinstance(reason, str) else "see worst.json"


def worst_figures(worst: list[WorstRun], out: Path) -> list[Path]:
    """The worst (rank 1) replayed run of each controller x scenario."""
    paths = []
    for w in worst:
        if w.rank != 1:
            continue
        r = w.result
        t = r.time
        fig = Figure(figsize=(8, 7))
        ax1, ax2, ax3 = fig.subplots(3, 1, sharex=True)
        mark = "o" if len(t) < 50 else None  # a run that failed early has few samples
        ax1.plot(t, np.degrees(r["ref"]), "k--", lw=1, marker=mark, label="reference")
        ax1.plot(t, np.degrees(r["theta"]), lw=1, marker=mark, label="angle")
        ax1.set_ylabel("angle [deg]")
        ax1.legend(loc="best", fontsize=8)
        ax2.plot(t, np.degrees(r.error), lw=0.8, marker=mark)
        ax2.set_ylabel("error e1 [deg]")
        ax3.plot(t, r["u"], lw=0.6, marker=mark)
        ax3.set_ylabel("command u [rad/s]")
        ax3.set_xlabel("time [s]")
        if r.eval_start < len(t) - 1:  # the window the indexes are taken over
            for ax in (ax1, ax2, ax3):
                ax.axvspan(t[r.eval_start], t[-1], color="0.93", zorder=0)
        row = w.row
        metric = next(k for k in INDEXES if k in row)
        what = (
            f"diverged at {row['diverge_time']:.3f} s:\n{_reason(w)}"
            if w.diverged
            else f"{metric} = {row[metric]:.4g} {INDEX_UNITS[metric]}"
        )
        fig.suptitle(
            f"worst run {row['run']} (point {row['point']}): {row['controller']}, "
            f"{row['scenario']}, {what}"
        )
        name = f"worst-{row['controller']}-{row['scenario']}.png"
        paths.append(save_png(fig, out / name))
    return paths
