"""Figures over the ensemble: each cell's band against the paper's value, and the
tracking-error envelopes. Drawn on Agg figures (no pyplot state), like
:mod:`ehakit.comparison.report`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from ehakit.comparison.bands import HIGH, LOW, MEDIAN, weighted_quantile
from ehakit.comparison.document import RANKED
from ehakit.comparison.members import EnsembleRuns

LABELS = {"Me_deg": "Me", "mu_deg": "μe", "sigma_deg": "σe"}


def _figure(rows: int, cols: int, width: float, height: float, **kwargs):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, cols, squeeze=False, **kwargs)


def fig_bands(section: Mapping[str, Any]):
    """Per scenario (rows) and index (columns): each controller's weighted 5-95 % band over
    the ensemble (bar), its median (tick), the default rig's value (circle) and the paper's
    measurement (black star), on a log scale; predicted controllers' bands are hatched."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    from ehakit.comparison.report import _style

    scenarios = list(section["cells"])
    fig, axes = _figure(len(scenarios), len(RANKED), 11.0, 2.9 * len(scenarios) + 0.8)
    seen: set[str] = set()

    def once(label: str) -> str | None:  # each kind of mark in the legend once
        if label in seen:
            return None
        seen.add(label)
        return label

    for row, s in zip(axes, scenarios, strict=True):
        entries = section["cells"][s]
        for ax, key in zip(row, RANKED, strict=True):
            shown = []
            for x, (c, entry) in enumerate(entries.items()):
                cell = entry[key]
                color, _ = _style(c, x)
                if cell["paper"] is not None:
                    shown.append(cell["paper"])
                    ax.plot(x + 0.3, cell["paper"], "*", color="k", ms=10, zorder=5,
                            label=once("paper (measured)"))  # fmt: skip
                if cell["low"] is None:
                    ax.text(x, 0.5, "no run", ha="center", color="red", fontsize="small",
                            transform=ax.get_xaxis_transform())  # fmt: skip
                    continue
                lo, hi = cell["low"], cell["high"]
                shown += [v for v in (lo, hi, cell["default_rig"]) if v]
                ax.bar(x, max(hi - lo, 1e-12), bottom=lo, width=0.5, color=color, alpha=0.35,
                       hatch="//" if entry["prediction"] else None, edgecolor=color, lw=1.0,
                       label=once("5-95 % band"))  # fmt: skip
                ax.plot([x - 0.25, x + 0.25], [cell["median"]] * 2, color=color, lw=2,
                        label=once("median"))  # fmt: skip
                if cell["default_rig"] is not None:
                    ax.plot(x, cell["default_rig"], "o", mfc="white", mec=color, mew=1.5,
                            label=once("default rig"), zorder=4)  # fmt: skip
            ax.set_yscale("log")
            if shown:
                ax.set_ylim(min(shown) / 1.4, max(shown) * 1.4)
            ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.yaxis.set_minor_locator(NullLocator())  # minor log ticks cost 2/3 of the drawing
            ax.set_xticks(range(len(entries)))
            ax.set_xticklabels(
                [f"{c}\n(prediction)" if e["prediction"] else c for c, e in entries.items()],
                fontsize="small",
            )
            ax.set_title(f"{s}: {LABELS[key]} [deg]", fontsize="medium")
            ax.grid(True, axis="y", lw=0.3, color="0.85")
    handles = [h for ax in axes.flat for h in ax.get_legend_handles_labels()[0]]
    if handles:
        fig.legend(handles=handles, loc="outside lower center", ncols=4, fontsize="small",
                   frameon=False)  # fmt: skip
    fig.suptitle(
        f"Each index over the ensemble ({section['members']} rigs): weighted "
        f"{100 * LOW:.0f}-{100 * HIGH:.0f} % band, median, default rig, the paper's value"
    )
    return fig


def envelope(errors: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """(3, points): the weighted 5 %, 50 % and 95 % quantiles of ``errors`` (members,
    points) at each point (NaN rows, runs without a value, left out)."""
    out = np.full((3, errors.shape[1]), np.nan)
    for j in range(errors.shape[1]):
        out[:, j] = weighted_quantile(errors[:, j], weights, [LOW, MEDIAN, HIGH])
    return out


def fig_envelopes(
    runs: EnsembleRuns,
    scenario: str,
    defaults: Mapping[str, Any] | None = None,
    paper: Mapping[str, float] | None = None,
):
    """Tracking error e1 [deg] over the index window, one panel per controller: the
    weighted 5-95 % envelope over the ensemble and its median, the default rig's e1 on top
    (``defaults[controller]``: a :class:`~ehakit.result.RunResult`), and ± the paper's Me
    (``paper[controller]``) dotted. Each panel has its own scale."""
    from ehakit.comparison.report import _style

    names = list(runs.controllers)
    fig, axes = _figure(len(names), 1, 9.0, 1.8 * len(names) + 0.8, sharex=True)
    t = runs.envelope_time[scenario]
    defaults = defaults or {}
    paper = paper or {}
    for i, (ax, c) in enumerate(zip(axes[:, 0], names, strict=True)):
        color, _ = _style(c, i)
        errors = runs.errors[(scenario, c)]
        if not np.isfinite(errors).any():
            ax.text(0.5, 0.5, f"{c}: no member run finished", transform=ax.transAxes,
                    ha="center", color="red")  # fmt: skip
            continue
        lo, med, hi = envelope(errors, runs.weights)
        ax.fill_between(t, lo, hi, color=color, alpha=0.3, lw=0, label="ensemble 5-95 %")
        ax.plot(t, med, color=color, lw=0.8, label="ensemble median")
        r = defaults.get(c)
        if r is not None:
            w = slice(r.eval_start, None)
            ax.plot(r.time[w], np.degrees(r.error[w]), color="k", lw=0.7, label="default rig",
                    zorder=5)  # fmt: skip
        if c in paper:
            for sign in (1, -1):
                ax.axhline(sign * paper[c], color="k", ls=":", lw=0.9,
                           label="± paper's Me" if sign > 0 else None)  # fmt: skip
        ax.axhline(0.0, color="0.5", lw=0.4)
        ax.set_ylabel(f"{c}\ne1 [deg]")
        if i == 0:
            ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.02), fontsize="x-small", ncols=4,
                      frameon=False)  # fmt: skip
    axes[-1, 0].set_xlabel("time [s] (index window)")
    fig.suptitle(
        f"Tracking error over the ensemble, {scenario} ({len(runs.names)} rigs), index window"
    )
    return fig


def write_ensemble_figures(
    runs: EnsembleRuns,
    section: Mapping[str, Any],
    out_dir,
    defaults: Mapping[tuple[str, str], Any] | None = None,
    scenarios: Sequence | None = None,
    on_figure: Callable[[str], None] | None = None,
) -> list[tuple[Any, str]]:
    """Draw :func:`fig_bands` and one :func:`fig_envelopes` per scenario into ``out_dir``;
    return ``(path, caption)`` pairs. ``defaults[(scenario, controller)]`` is the default
    rig's RunResult (drawn on the envelopes); ``scenarios`` the Scenario objects (the
    paper's Me on the envelopes); ``on_figure(stem)`` is called after each file."""
    from pathlib import Path

    from ehakit.comparison.report import paper_values
    from ehakit.outdir import atomic_path
    from ehakit.render import save_png

    out_dir = Path(out_dir)
    n = section["members"]
    made = []
    path = out_dir / "ensemble_bands.png"
    with atomic_path(path) as tmp:  # recorded by the output folder, then renamed
        save_png(fig_bands(section), tmp)
    if on_figure is not None:
        on_figure(path.stem)
    made.append((path, f"Each index over the ensemble of {n} rigs: the weighted 5-95 % band "
                       "(bar; hatched: a prediction, cells no calibration used), its median, "
                       "the default rig (circle) and the paper's measurement (star). "
                       "Log scale."))  # fmt: skip
    defaults = defaults or {}
    for scen in scenarios or []:
        paper = {c: (paper_values(scen, c) or {}).get("Me_deg") for c in runs.controllers}
        paper = {c: v for c, v in paper.items() if v is not None}
        mine = {c: defaults.get((scen.name, c)) for c in runs.controllers}
        path = out_dir / f"ensemble_errors_{scen.name}.png"
        with atomic_path(path) as tmp:
            save_png(fig_envelopes(runs, scen.name, mine, paper), tmp)
        if on_figure is not None:
            on_figure(path.stem)
        made.append((path, f"Tracking error over the ensemble, {scen.name}: the weighted "
                           "5-95 % envelope and median of e1 over the index window, the "
                           "default rig's e1 (black) and ± the paper's Me (dotted)."))  # fmt: skip
    return made


__all__ = ["envelope", "fig_bands", "fig_envelopes", "write_ensemble_figures"]
