"""Per controller x scenario statistics of a finished Monte Carlo study.

For every index of :data:`ehakit.metrics.INDEXES` (degrees for the tracking indexes,
rad/s for the effort ones, a fraction for ``sat_frac``; larger is worse for all): the
median, the 95th percentile (linear interpolation) and the worst (maximum) over the runs
that finished, with the number of runs and the divergence rate. ``sensitivity`` is the
Spearman rank correlation of the study's ``worst_by`` index with each sampled parameter
over the finished runs: which parameter drives the error.

The table is read one index column at a time, so memory grows with the number of runs
(8 bytes per run and column), never with the number of columns.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from ehakit import jsonio
from ehakit.metrics import INDEXES
from ehakit.study.design import Study
from ehakit.study.store import StudyFolder, atomic_write_bytes

STATS = ("median", "p95", "worst")


def _finite_or_none(value: float) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def _groups(folder: StudyFolder) -> pd.DataFrame:
    frame = folder.read_arrow(["controller", "scenario", "diverged"]).to_pandas()
    frame["controller"] = frame["controller"].astype("category")
    frame["scenario"] = frame["scenario"].astype("category")
    return frame


def varying_columns(study: Study) -> list[str]:
    """Parameter columns that vary between points (random parameters and sweep axes)."""
    return [a.key.text for a in study.axes] + [p.key.text for p in study.random_parameters]


def summarize(folder: StudyFolder, study: Study) -> dict:
    """Statistics per controller x scenario as plain data (see the module docstring).

    Returns ``{"study", "runs", "groups": [{controller, scenario, runs, diverged,
    divergence_rate, first_divergence_s, indexes: {name: {median, p95, worst, finished}},
    sensitivity: {parameter: rho}}]}``; a statistic with no data is None (null in JSON).
    """
    base = _groups(folder)
    keys = [(c.name, s.name) for c in study.controllers for s in study.scenarios]
    masks = {
        k: ((base["controller"] == k[0]) & (base["scenario"] == k[1])).to_numpy() for k in keys
    }
    diverged = base["diverged"].to_numpy(bool)
    groups = {}
    for key, mask in masks.items():
        n = int(mask.sum())
        k = int(diverged[mask].sum())
        groups[key] = {
            "controller": key[0],
            "scenario": key[1],
            "runs": n,
            "diverged": k,
            "divergence_rate": k / n if n else None,
            "first_divergence_s": None,
            "indexes": {},
            "sensitivity": {},
        }
    times = folder.read_arrow(["diverge_time"]).column(0).to_numpy(zero_copy_only=False)
    for key, mask in masks.items():
        t = times[mask & diverged]
        groups[key]["first_divergence_s"] = _finite_or_none(t.min()) if t.size else None
    del times
    primary = None
    for name in INDEXES:
        col = folder.read_arrow([name]).column(0).to_numpy(zero_copy_only=False)
        for key, mask in masks.items():
            values = col[mask & ~diverged]
            values = values[np.isfinite(values)]
            if values.size:
                stats = {
                    "median": float(np.median(values)),
                    "p95": float(np.percentile(values, 95)),
                    "worst": float(values.max()),
                }
            else:
                stats = dict.fromkeys(STATS)
            groups[key]["indexes"][name] = {**stats, "finished": int(values.size)}
        if name == study.worst_by:
            primary = col
        del col
    from scipy.stats import spearmanr

    for param in varying_columns(study):
        col = folder.read_arrow([param]).column(0).to_numpy(zero_copy_only=False)
        for key, mask in masks.items():
            sel = mask & ~diverged & np.isfinite(col) & np.isfinite(primary)
            rho = None
            if sel.sum() >= 3 and np.ptp(col[sel]) > 0 and np.ptp(primary[sel]) > 0:
                rho = _finite_or_none(spearmanr(col[sel], primary[sel]).statistic)
            groups[key]["sensitivity"][param] = rho
    return {
        "study": study.name,
        "runs": len(base),
        "worst_by": study.worst_by,
        "groups": list(groups.values()),
    }


def summary_frame(summary: dict) -> pd.DataFrame:
    """Long table: one row per controller x scenario x index."""
    rows = []
    for g in summary["groups"]:
        for name, s in g["indexes"].items():
            rows.append(
                {
                    "controller": g["controller"],
                    "scenario": g["scenario"],
                    "index": name,
                    "runs": g["runs"],
                    "finished": s["finished"],
                    "diverged": g["diverged"],
                    "divergence_rate": g["divergence_rate"],
                    **{k: s[k] for k in STATS},
                }
            )
    return pd.DataFrame(rows)


def save_summary(summary: dict, root: Path) -> list[Path]:
    """Write ``summary.json`` and ``summary.csv`` (nulls as empty fields) into ``root``."""
    js = root / "summary.json"
    atomic_write_bytes(js, jsonio.dumps(summary).encode())
    csv = root / "summary.csv"
    atomic_write_bytes(csv, summary_frame(summary).to_csv(index=False, na_rep="").encode())
    return [js, csv]


def summary_table(summary: dict, indexes: tuple[str, ...] = ("Me_deg", "mu_deg", "sigma_deg")):
    """A :class:`rich.table.Table` of the summary, one row per group and index (median, p95,
    worst in their own columns), so it reads at 80 columns: a row per group with an
    index per column wrapped into unreadable stacks there."""
    from rich import box
    from rich.table import Table

    table = Table(title=f"{summary['study']}: {summary['runs']} runs", box=box.SIMPLE_HEAD,
                  padding=0, show_edge=False)  # fmt: skip
    left = ("controller", "scenario", "index")
    for head in ("controller", "scenario", "runs", "diverged", "index", *STATS):
        justify = "left" if head in left else "right"
        table.add_column(head, justify=justify, no_wrap=True, min_width=len(head))

    def fmt(v):
        return "-" if v is None else f"{v:.3g}"

    for g in summary["groups"]:
        rate = g["divergence_rate"]
        head = [
            g["controller"],
            g["scenario"],
            str(g["runs"]),
            f"{100 * rate:.1f} %" if rate is not None else "-",
        ]
        for i, name in enumerate(indexes):
            cells = head if i == 0 else [""] * len(head)
            table.add_row(*cells, name, *(fmt(g["indexes"][name][stat]) for stat in STATS),
                          end_section=i == len(indexes) - 1)  # fmt: skip
    return table
