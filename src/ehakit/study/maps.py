"""Maps of a sweep: every index and the divergence over a 1-D or 2-D parameter grid.

``sweep.csv`` holds one row per grid point x controller x scenario (the axis values, the
indexes and ``diverged`` / ``diverge_time``; empty fields where a run diverged).
``map-<controller>-<scenario>.png`` has one panel per index and one for divergence: a
heat map over (x, y) for two axes, a curve over x for one; diverged cells are left blank
(grey) in the index panels and coloured by the divergence time in the divergence panel.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from ehakit.metrics import INDEX_UNITS, INDEXES
from ehakit.study.design import Axis, Study
from ehakit.study.figures import save_png
from ehakit.study.keys import base_object, field_meta
from ehakit.study.sampling import grid_shape
from ehakit.study.store import StudyFolder, atomic_write_bytes


def sweep_frame(folder: StudyFolder, study: Study) -> pd.DataFrame:
    """The sweep's rows: controller, scenario, axis values, divergence and indexes."""
    axes = [a.key.text for a in study.axes]
    cols = ["run", "point", "controller", "scenario", *axes, "diverged", "diverge_time", "reason"]
    return folder.read([*cols, *INDEXES])


def save_sweep_csv(frame: pd.DataFrame, root: Path) -> Path:
    """Write ``sweep.csv`` (missing values as empty fields, never NaN)."""
    path = root / "sweep.csv"
    atomic_write_bytes(path, frame.to_csv(index=False, na_rep="").encode())
    return path


def _ticks(ax, which: str, grid: Axis) -> None:
    """A 1-D curve's x axis: log scale where the grid is logarithmic, ticks at the grid
    values if few (slanted, so that close values on a log axis do not overlap)."""
    axis = ax.xaxis if which == "x" else ax.yaxis
    if grid.scale == "log":
        (ax.set_xscale if which == "x" else ax.set_yscale)("log")
    axis.set_minor_formatter(NullFormatter())
    if len(grid.values) <= 8:
        axis.set_ticks(list(grid.values), [f"{v:.3g}" for v in grid.values])
        axis.set_minor_formatter(NullFormatter())
    ax.tick_params(axis=which, labelrotation=35 if which == "x" else 0, labelsize=8)


#: At most this many labelled cells per heat-map axis (every k-th value otherwise).
MAX_LABELS = 10


def _cell_ticks(ax, which: str, grid: Axis) -> None:
    """A heat map's axis in cell units: one equal cell per grid value (even rows and
    columns whatever the spacing), labelled with the values at the cell centres."""
    values = list(grid.values)
    step = max(1, -(-len(values) // MAX_LABELS))
    where = list(range(0, len(values), step))
    axis = ax.xaxis if which == "x" else ax.yaxis
    axis.set_ticks(where, [f"{values[i]:.3g}" for i in where])
    axis.set_minor_formatter(NullFormatter())
    if which == "x":
        ax.tick_params(axis="x", labelrotation=35, labelsize=8)
    else:
        ax.tick_params(axis="y", labelsize=8)


def axis_label(study: Study, axis: Axis) -> str:
    """``key [unit]`` of a sweep axis (and its scale if logarithmic)."""
    key = axis.key
    try:
        obj = base_object(key, study.rig, study.scenarios[0], study.controllers[0])
        unit = field_meta(key, obj).get("unit", "")
    except Exception:  # a key without a declared field: the bare key
        unit = ""
    text = f"{key.text} [{unit}]" if unit and unit != "-" else key.text
    return f"{text}, log grid" if axis.scale == "log" else text


def grid_of(part: pd.DataFrame, study: Study, column: str) -> np.ndarray:
    """``column`` of one controller x scenario as an (ny, nx) array in grid order (NaN where
    missing, in memory only)."""
    shape = grid_shape(study)
    nx = shape[0]
    ny = shape[1] if len(shape) > 1 else 1
    out = np.full(ny * nx, np.nan)
    out[part["point"].to_numpy(int)] = part[column].to_numpy(float)
    return out.reshape(ny, nx)


def map_figures(frame: pd.DataFrame, study: Study, out: Path) -> list[Path]:
    """One map figure per controller x scenario."""
    paths = []
    x_axis = study.axes[0]
    y_axis = study.axes[1] if len(study.axes) > 1 else None
    for ctrl in study.controllers:
        for scen in study.scenarios:
            sel = (frame["controller"] == ctrl.name) & (frame["scenario"] == scen.name)
            part = frame[sel]
            fig = Figure(figsize=(15, 7))
            axes = fig.subplots(2, 4).ravel()
            diverged = grid_of(part, study, "diverged") > 0.5
            panels = [*INDEXES, "diverge_time"]
            for ax, name in zip(axes, panels, strict=True):
                values = grid_of(part, study, name)
                label = (
                    "diverge time [s]"
                    if name == "diverge_time"
                    else f"{name} [{INDEX_UNITS[name]}]"
                )
                if name != "diverge_time":
                    values = np.where(diverged, np.nan, values)
                if y_axis is None:
                    ax.plot(x_axis.values, values[0], "o-", ms=3)
                    bad = np.asarray(x_axis.values)[diverged[0]]
                    if bad.size:
                        for xb in bad:
                            ax.axvline(xb, color="tab:red", alpha=0.3)
                    ax.set_ylabel(label)
                else:
                    ax.set_facecolor("0.85")
                    xe = np.arange(len(x_axis.values) + 1) - 0.5
                    ye = np.arange(len(y_axis.values) + 1) - 0.5
                    if name == "diverge_time":
                        # Finished cells pale green; diverged ones coloured by the time.
                        finished = np.ma.masked_where(diverged, np.ones_like(values))
                        ax.pcolormesh(xe, ye, finished, shading="flat", cmap="Greens", vmin=0,
                                      vmax=4)  # fmt: skip
                    masked = np.ma.masked_invalid(values)
                    if masked.count():
                        mesh = ax.pcolormesh(
                            xe, ye, masked, shading="flat",
                            cmap="magma_r" if name == "diverge_time" else "viridis",
                        )  # fmt: skip
                        fig.colorbar(mesh, ax=ax, label=label)
                    _cell_ticks(ax, "x", x_axis)
                    _cell_ticks(ax, "y", y_axis)
                    ax.set_ylabel(axis_label(study, y_axis), fontsize=9)
                if y_axis is None:
                    _ticks(ax, "x", x_axis)
                ax.set_xlabel(axis_label(study, x_axis), fontsize=9)
                n_bad = int(diverged.sum())
                ax.set_title(
                    f"diverged: {n_bad} of {diverged.size}" if name == "diverge_time" else name,
                    fontsize=10,
                )
            fig.suptitle(f"{study.name}: {ctrl.name}, {scen.name}")
            paths.append(save_png(fig, out / f"map-{ctrl.name}-{scen.name}.png"))
    return paths


def sweep_table(frame: pd.DataFrame, study: Study, index: str = "Me_deg"):
    """A :class:`rich.table.Table`: per controller x scenario, the divergence count and the
    grid points with the lowest and highest ``index`` among finished runs."""
    from rich.table import Table

    axes = [a.key.text for a in study.axes]
    from rich import box

    table = Table(title=f"{study.name}: {study.n_points} grid points", box=box.SIMPLE_HEAD,
                  collapse_padding=True)  # fmt: skip
    # Names keep their full width; the long "best/worst at key = value" cells wrap or fold.
    for head, names in (("controller", [c.name for c in study.controllers]),
                        ("scenario", [s.name for s in study.scenarios])):  # fmt: skip
        table.add_column(head, no_wrap=True, min_width=max(len(head), *map(len, names)))
    table.add_column("diverged", justify="right", no_wrap=True)
    for head in (f"best {index}", f"worst {index}"):
        table.add_column(head, overflow="fold")

    def at(row) -> str:
        where = ", ".join(f"{a} = {row[a]:.4g}" for a in axes)
        return f"{row[index]:.4g} at {where}"

    for ctrl in study.controllers:
        for scen in study.scenarios:
            part = frame[(frame["controller"] == ctrl.name) & (frame["scenario"] == scen.name)]
            ok = part[~part["diverged"]]
            best = at(ok.loc[ok[index].idxmin()]) if len(ok) else "-"
            worst = at(ok.loc[ok[index].idxmax()]) if len(ok) else "-"
            table.add_row(
                ctrl.name, scen.name, f"{int(part['diverged'].sum())} of {len(part)}", best, worst
            )
    return table
