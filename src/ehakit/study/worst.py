"""The worst runs of a study, re-simulated with full logs for replay.

Rows carry no logs (that would not fit in memory at scale). Since every run is a pure
function of (study, run number), the worst K per controller x scenario are found in the
table and simulated again with full logs, which costs K runs. Ranking: diverged runs
first (earliest divergence first), then the study's ``worst_by`` index, largest first.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from ehakit import jsonio
from ehakit.result import RunResult
from ehakit.sim.batch import simulate_batch
from ehakit.sim.run import prepare, resolve
from ehakit.study.design import Study
from ehakit.study.runs import build_runs
from ehakit.study.store import StudyFolder, atomic_write_bytes


@dataclass(frozen=True)
class WorstRun:
    """A replayed run: its table row and its full log as a :class:`RunResult`."""

    row: dict
    rank: int
    result: RunResult

    @property
    def diverged(self) -> bool:
        """Whether the run diverged (its log then ends at the failing sample)."""
        return bool(self.row["diverged"])


def select_worst(folder: StudyFolder, study: Study, k: int) -> pd.DataFrame:
    """Table rows of the ``k`` worst runs per controller x scenario, worst first."""
    cols = ["run", "point", "controller", "scenario", "diverged", "diverge_time", "reason"]
    cols.append(study.worst_by)
    frame = folder.read(cols)
    if k <= 0 or frame.empty:
        return frame.iloc[0:0]
    frame["_t"] = frame["diverge_time"].fillna(np.inf)
    frame["_m"] = -frame[study.worst_by].fillna(-np.inf)
    frame["_d"] = ~frame["diverged"]
    ordered = frame.sort_values(["controller", "scenario", "_d", "_t", "_m", "run"])
    worst = ordered.groupby(["controller", "scenario"], sort=False, observed=True).head(k)
    return worst.drop(columns=["_t", "_m", "_d"]).reset_index(drop=True)


def replay(study: Study, rows: pd.DataFrame) -> list[WorstRun]:
    """Re-simulate the runs of ``rows`` with full logs (diverged ones up to the failure)."""
    specs = []
    for point, run in zip(rows["point"], rows["run"], strict=True):
        runs, cols = build_runs(study, int(point), int(point) + 1)
        specs.append(runs[cols["run"].index(int(run))])
    if not specs:
        return []
    logs = simulate_batch(specs, keep_logs=True).logs
    out = []
    rank: dict[tuple[str, str], int] = {}
    for spec, log, (_, row) in zip(specs, logs, rows.iterrows(), strict=True):
        group = (row["controller"], row["scenario"])
        rank[group] = rank.get(group, 0) + 1
        inputs = prepare(spec.controller, spec.scenario, spec.rig, spec.seed)
        result = RunResult(
            log=log,
            controller=resolve(spec.controller, spec.rig),
            scenario=spec.scenario,
            rig=spec.rig,
            seed=spec.seed,
            eval_start=inputs.eval_start,
            u_limit=inputs.u_limit,
        )
        out.append(WorstRun(row=row.to_dict(), rank=rank[group], result=result))
    return out


def _plain_row(row: dict) -> dict:
    out = {}
    for key, value in row.items():
        if isinstance(value, (np.integer,)):
            value = int(value)
        elif isinstance(value, (float, np.floating)):
            value = float(value) if np.isfinite(value) else None
        elif isinstance(value, np.bool_):
            value = bool(value)
        out[key] = value
    return out


def save_worst(worst: list[WorstRun], root: Path) -> list[Path]:
    """Write each replayed log as CSV (units in the header) and ``worst.json`` describing them.

    File names: ``worst/<controller>-<scenario>-<rank>.csv``.
    """
    folder = root / "worst"
    entries, paths = [], []
    for w in worst:
        name = f"{w.row['controller']}-{w.row['scenario']}-{w.rank}.csv"
        w.result.to_csv(folder / name)  # atomic, recorded by the output folder
        paths.append(folder / name)
        entries.append(
            {
                "file": name,
                "rank": w.rank,
                **_plain_row(w.row),
                "rig": w.result.rig.to_dict(),
                "controller_settings": w.result.controller.to_dict(),
                "scenario_settings": {
                    "load_mass": w.result.scenario.load_mass,
                    "duration": w.result.scenario.duration,
                    "eval_window": w.result.scenario.eval_window,
                },
            }
        )
    index = folder / "worst.json"
    text = jsonio.dumps(entries)
    atomic_write_bytes(index, text.encode())
    return [*paths, index]
