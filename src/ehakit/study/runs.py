"""A study's runs, chunk by chunk: the pure task every executor runs.

Rows are ordered point by point, then controller, then scenario (the study's list
orders); ``run = point x runs_per_point + controller_index x n_scenarios + scenario_index``.
:func:`run_chunk` depends only on the study and the chunk number, so a retried, resumed or
remotely executed chunk returns the same rows.
"""

from __future__ import annotations

import threading

import numpy as np
import pyarrow as pa

from ehakit.metrics import INDEXES
from ehakit.params.spec import ParameterError
from ehakit.sim.batch import RunSpec, simulate_batch
from ehakit.sim.run import prepare
from ehakit.study import keys
from ehakit.study.design import SWEEP, Study
from ehakit.study.sampling import grid_values, noise_seeds, unit_draws

# numba's default (workqueue) threading layer must not be entered by two threads at once;
# a Dask worker with several threads therefore runs its chunks one after another.
_ENGINE_LOCK = threading.Lock()


def chunk_points(study: Study, chunk: int) -> tuple[int, int]:
    """Point range ``[start, stop)`` of ``chunk``."""
    if not 0 <= chunk < study.n_chunks:
        raise IndexError(f"chunk {chunk} outside 0..{study.n_chunks - 1}")
    start = chunk * study.chunk_size
    return start, min(start + study.chunk_size, study.n_points)


def schema(study: Study) -> pa.Schema:
    """Arrow schema of the result table (identical for every chunk)."""
    fields = [
        pa.field("run", pa.int64(), nullable=False),
        pa.field("point", pa.int64(), nullable=False),
        pa.field("controller", pa.string(), nullable=False),
        pa.field("scenario", pa.string(), nullable=False),
        pa.field("seed", pa.int64(), nullable=False),
    ]
    fields += [pa.field(c, pa.float64()) for c in study.columns]
    fields += [
        pa.field("diverged", pa.bool_(), nullable=False),
        pa.field("diverge_time", pa.float64()),
        pa.field("reason", pa.string()),
    ]
    fields += [pa.field(name, pa.float64()) for name in INDEXES]
    return pa.schema(fields, metadata={"ehakit.study": study.name})


def _point_values(study: Study, start: int, stop: int) -> dict[tuple[str, int, int], np.ndarray]:
    """Value arrays (one per point) keyed by (column, controller index, scenario index);
    absent where the column does not apply to that controller."""
    m = stop - start
    out: dict[tuple[str, int, int], np.ndarray] = {}
    combos = [
        (ci, si, c, s)
        for ci, c in enumerate(study.controllers)
        for si, s in enumerate(study.scenarios)
    ]
    if study.kind == SWEEP:
        grid = grid_values(study, start, stop)
        for j, axis in enumerate(study.axes):
            for ci, si, c, _ in combos:
                if axis.key.applies_to(c.name):
                    out[(axis.key.text, ci, si)] = grid[:, j]
    draws = unit_draws(study, start, stop)
    column = {p.key.text: j for j, p in enumerate(study.random_parameters)}
    for p in study.parameters:
        u = draws[:, column[p.key.text]] if p.dist.random else np.zeros(m)
        for ci, si, c, s in combos:
            if p.key.applies_to(c.name):
                nom = keys.nominal(p.key, keys.base_object(p.key, study.rig, s, c))
                out[(p.key.text, ci, si)] = p.dist.ppf(u, nom)
    return out


def build_runs(study: Study, start: int, stop: int) -> tuple[list[RunSpec], dict[str, list]]:
    """RunSpecs of points ``start..stop-1`` and the per-row identity and parameter columns.

    Raises :class:`ParameterError` naming the point and the values if a sampled
    combination is invalid (e.g. a sampled ``eval_window`` longer than ``duration``).
    """
    values = _point_values(study, start, stop)
    seeds = noise_seeds(study, start, stop)
    all_keys = [a.key for a in study.axes] + [p.key for p in study.parameters]
    cols: dict[str, list] = {"run": [], "point": [], "seed": []}
    cols.update({c: [] for c in study.columns})
    runs: list[RunSpec] = []
    n_s = len(study.scenarios)
    for row, point in enumerate(range(start, stop)):
        for ci, ctrl in enumerate(study.controllers):
            for si, scen in enumerate(study.scenarios):
                chosen = {
                    k: float(values[(k.text, ci, si)][row])
                    for k in all_keys
                    if (k.text, ci, si) in values
                }
                try:
                    rig, scenario, controller = keys.apply(chosen, study.rig, scen, ctrl)
                except ParameterError as exc:
                    shown = ", ".join(f"{k.text} = {v:g}" for k, v in chosen.items())
                    raise ParameterError(
                        f"point {point} ({ctrl.name}, {scen.name}; {shown}): {exc}"
                    ) from None
                runs.append(RunSpec(controller, scenario, rig, seed=int(seeds[row])))
                cols["run"].append(point * study.runs_per_point + ci * n_s + si)
                cols["point"].append(point)
                cols["seed"].append(int(seeds[row]))
                for k in all_keys:
                    cols[k.text].append(chosen.get(k))
    return runs, cols


def check_runs(study: Study, runs: list[RunSpec], cols: dict[str, list]) -> None:
    """Pack every run as the engine will and run the pre-run physics checks
    (:func:`ehakit.sim.preflight.check_run`); raise :class:`ParameterError` naming the
    first point whose inputs are refused (a start outside the actuator's range, an RK4
    step above the plant's bound, a reference above Nyquist)."""
    from ehakit.sim.preflight import check_run

    for i, spec in enumerate(runs):
        try:
            prepare(spec.controller, spec.scenario, spec.rig, spec.seed)
            check_run(spec.controller, spec.scenario, spec.rig)  # RK4 bound, Nyquist
        except (ParameterError, ValueError) as exc:
            shown = ", ".join(
                f"{c} = {cols[c][i]:g}" for c in study.columns if cols[c][i] is not None
            )
            raise ParameterError(
                f"point {cols['point'][i]} ({spec.controller.name}, {spec.scenario.name}; "
                f"{shown}): {exc}"
            ) from None


def _nullable(values: np.ndarray | list) -> pa.Array:
    """float64 array with NaN/None stored as null (files never hold NaN for 'missing')."""
    arr = np.array([np.nan if v is None else v for v in values], dtype=float)
    return pa.array(arr, type=pa.float64(), mask=~np.isfinite(arr))


def run_chunk(study: Study, chunk: int, threads: int | None = 1) -> pa.Table:
    """Simulate every run of ``chunk`` on ``threads`` engine threads; return its rows.

    Diverged runs have ``diverged = true``, ``diverge_time`` [s] and ``reason`` set and
    null indexes; finished runs have null ``diverge_time`` and ``reason``.
    """
    start, stop = chunk_points(study, chunk)
    runs, cols = build_runs(study, start, stop)
    try:
        with _ENGINE_LOCK:
            table = simulate_batch(runs, workers=threads).table
    except (ParameterError, ValueError):
        check_runs(study, runs, cols)  # raises naming the point
        raise
    diverged = table["diverged"].to_numpy(dtype=bool)
    reason = [r if d else None for r, d in zip(table["reason"], diverged, strict=True)]
    arrays = [
        pa.array(cols["run"], pa.int64()),
        pa.array(cols["point"], pa.int64()),
        pa.array(list(table["controller"]), pa.string()),
        pa.array(list(table["scenario"]), pa.string()),
        pa.array(cols["seed"], pa.int64()),
        *(_nullable(cols[c]) for c in study.columns),
        pa.array(diverged, pa.bool_()),
        _nullable(np.where(diverged, table["diverge_time"].to_numpy(float), np.nan)),
        pa.array(reason, pa.string()),
        *(_nullable(np.where(diverged, np.nan, table[n].to_numpy(float))) for n in INDEXES),
    ]
    return pa.Table.from_arrays(arrays, schema=schema(study))
