"""Batches of closed-loop runs on all cores, with indexes (and optionally logs) per run.

Each run is packed with :func:`ehakit.sim.run.prepare`, exactly as :func:`simulate` packs
it. Runs that share their sample count, period and RK4 substeps advance together in
groups of :data:`~ehakit.sim.kernel.LANES` (:func:`~ehakit.sim.kernel.closed_loop_lanes`):
the controllers run lane by lane, the plant's RK4 runs on all lanes in one vectorised
loop, and the groups are spread over the cores. Every lane does the single-run arithmetic,
so each log and index equals :func:`~ehakit.simulate`'s bit for bit. Runs that diverge are
flagged in the table, never raised.

A plug-in controller cannot corrupt another run: its step is compiled with numba's bounds
check (:mod:`ehakit.control.guard`), so an index outside its arrays raises instead of
writing into the next lane's memory. The lane group of a run that faults is run again one
run at a time (each lane's log is the single run's, bit for bit): the runs that fault are
named, the others finish as if alone.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import cast

import numpy as np
import pandas as pd

from ehakit.control.base import Controller
from ehakit.control.guard import PartFailed, describe
from ehakit.control.interface import PluginError
from ehakit.metrics import INDEXES, all_indexes
from ehakit.params.rig import Rig
from ehakit.scenario import Scenario
from ehakit.sim.kernel import COL, FULL_COLUMNS, LANES, METRIC_COLUMNS, closed_loop_lanes
from ehakit.sim.run import LoopInputs, diagnose_fault, failure_message, prepare, run_compiled

# Bytes of log one chunk may hold, and lane groups per thread in a chunk; chunks set how
# often ``progress`` is called.
CHUNK_BYTES = 64 * 2**20
CHUNK_GROUPS = 8


@dataclass(frozen=True)
class RunSpec:
    """One run of a batch: controller, scenario, truth rig and sensor-noise seed.

    ``controller`` is any registered controller (:func:`ehakit.make_controller`),
    ``scenario`` a :class:`~ehakit.scenario.Scenario` (:func:`ehakit.load_scenario`),
    ``rig`` the truth :class:`~ehakit.params.Rig` (:func:`ehakit.load_rig`) and ``seed``
    the sensor-noise stream's seed (used only if the rig has noise).

    Examples
    --------
    >>> import ehakit as ek
    >>> run = ek.RunSpec(ek.make_controller("pid"), ek.load_scenario("fast-light"),
    ...                  ek.load_rig(), seed=1)
    >>> run.controller.name, run.scenario.name, run.rig.name
    ('pid', 'fast-light', 'paper-evidence')
    """

    controller: Controller
    scenario: Scenario
    rig: Rig
    seed: int = 0


#: ``status`` of a run whose plug-in faulted (its message is in ``BatchResult.faults``).
PLUGIN_FAULT = -1


@dataclass(frozen=True)
class Window:
    """What a batch reduction (``simulate_batch(reduce=...)``) sees of one chunk of runs.

    ``columns`` maps a log column name to a ``(runs, samples)`` array: ``e1``, ``u``,
    ``u_drive`` over each run's evaluation window, or every name of
    :data:`~ehakit.sim.kernel.FULL_COLUMNS` over the whole run when the batch keeps logs.
    ``first_sample`` [-] is the sample index of column 0 (the window's start, or 0),
    ``sample_time`` [s] the period shared by the chunk, ``finished`` which runs did not
    diverge (a diverged run's samples after its failure are zeros).
    """

    runs: Sequence[RunSpec]
    columns: Mapping[str, np.ndarray]
    first_sample: np.ndarray
    sample_time: float
    finished: np.ndarray

    def times(self) -> np.ndarray:
        """Time [s] of every sample of ``columns``, one row per run."""
        n = next(iter(self.columns.values())).shape[1]
        return (self.first_sample[:, None] + np.arange(n)[None, :]) * self.sample_time


@dataclass(frozen=True)
class BatchResult:
    """Outcome of :func:`simulate_batch`.

    ``table`` has one row per :class:`RunSpec`, in order, with columns ``run``,
    ``controller``, ``scenario``, ``seed``, ``diverged``, ``diverge_time`` [s] (NaN if the
    run finished), ``reason`` ("" if it finished) and every name of
    :data:`ehakit.metrics.INDEXES` over the scenario's evaluation window (NaN if diverged).
    ``logs`` holds each run's full log (:data:`~ehakit.sim.kernel.FULL_COLUMNS`) if asked
    for, else None; a diverged run's log ends with the last sample before the failure.
    ``faults`` maps a run whose plug-in faulted (``on_plugin_fault="flag"``) to the message
    naming the plug-in, the slot and the time; that run's row is flagged ``diverged`` with
    the message as ``reason``, its log (if kept) is empty.

    Examples
    --------
    >>> import ehakit as ek
    >>> short = ek.load_scenario("fast-light").with_overrides({"duration": 1.0,
    ...                                                         "eval_window": 0.5})
    >>> runs = [ek.RunSpec(ek.make_controller(c), short, ek.load_rig()) for c in ("pid", "stw")]
    >>> result = ek.simulate_batch(runs, keep_logs=True)
    >>> list(result.table["controller"]), bool(result.table["diverged"].any())
    (['pid', 'stw'], False)
    >>> result.logs[0].shape                    # 1000 samples x 23 columns (FULL_COLUMNS)
    (1000, 23)
    """

    table: pd.DataFrame
    logs: list[np.ndarray] | None
    faults: dict[int, str] = field(default_factory=dict)


def _submit_lanes(
    pool, parts, plant, ctrl, model, obs, sensor, ref, x0, mem, est, noise, n_steps, ts,
    substeps, log_start, full, logs, fail, status, k_end,
):  # fmt: skip
    """Queue the stacked runs (equal n_steps, ts, substeps) on ``pool``, one task per lane
    group; return the futures.

    :func:`closed_loop_lanes` releases the GIL, so the pool's threads run on separate
    cores; each takes the next lane group when it finishes one, which balances the load
    even when runs diverge early or the machine is shared. Each group writes only its own
    rows.
    """
    n = plant.shape[0]

    def group(first: int) -> None:
        closed_loop_lanes(
            *parts, first, min(LANES, n - first), plant, ctrl, model, obs, sensor, ref, x0,
            mem, est, n_steps, ts, substeps, noise, log_start, full, logs, fail, status, k_end,
        )  # fmt: skip

    return [pool.submit(group, first) for first in range(0, n, LANES)]


def _execute_python(inputs: list[LoopInputs], full: bool):
    """Plain-Python controllers: one run after another (they hold the GIL)."""
    from ehakit.sim.python_loop import python_loop

    n_steps = inputs[0].n_steps
    start = 0 if full else inputs[0].eval_start
    cols = len(FULL_COLUMNS) if full else len(METRIC_COLUMNS)
    logs = np.zeros((len(inputs), n_steps - start, cols))
    status = np.zeros(len(inputs), dtype=np.int64)
    k_end = np.zeros(len(inputs), dtype=np.int64)
    fail = np.zeros(inputs[0].x0.shape[0])
    for j, p in enumerate(inputs):
        try:
            status[j], k_end[j] = python_loop(p.python, p, full, logs[j], fail)
        except PartFailed as failed:
            raise PluginError(describe(failed, {})) from None
    return logs, status, k_end


def _start_chunk(pool, inputs: list[LoopInputs], full: bool):
    """Start packed inputs of equal timing and log length on ``pool``; return
    ``(logs, status, k_end, futures)`` (the arrays fill in as the futures finish).
    Plain-Python controllers run here and now, with no futures."""
    if inputs[0].python is not None:
        return (*_execute_python(inputs, full), [])
    n = len(inputs)
    n_steps = inputs[0].n_steps
    start = np.array([0 if full else p.eval_start for p in inputs], dtype=np.int64)
    rows = n_steps - int(start[0])
    cols = len(FULL_COLUMNS) if full else len(METRIC_COLUMNS)
    logs = np.zeros((n, rows, cols))
    status = np.zeros(n, dtype=np.int64)
    k_end = np.zeros(n, dtype=np.int64)
    futures = _submit_lanes(
        pool,
        inputs[0].parts,
        np.stack([p.plant for p in inputs]),
        np.stack([p.controller for p in inputs]),
        np.stack([p.model for p in inputs]),
        np.stack([p.observer for p in inputs]),
        np.stack([p.sensor for p in inputs]),
        np.stack([p.reference for p in inputs]),
        np.stack([p.x0 for p in inputs]),
        _stack([p.memory for p in inputs]),
        _stack([p.estimate for p in inputs]),
        np.stack([p.noise for p in inputs]),
        n_steps,
        inputs[0].sample_time,
        inputs[0].substeps,
        start,
        full,
        logs,
        np.zeros((n, inputs[0].x0.shape[0])),
        status,
        k_end,
    )
    return logs, status, k_end, futures


def _isolate(chunk, lanes, full, logs, status, k_end, idx, faults) -> None:
    """Run a lane group whose plug-in raised again one run at a time, each on its own
    arrays; a run that faults gets :data:`PLUGIN_FAULT` and its message in ``faults``."""
    for j in lanes:
        p = chunk[j]
        logs[j] = 0.0
        try:
            status[j], k_end[j] = run_compiled(p, 0 if full else p.eval_start, full, logs[j],
                                            np.zeros_like(p.x0))  # fmt: skip
        except Exception as exc:
            status[j], k_end[j] = PLUGIN_FAULT, 0
            faults[idx[j]] = diagnose_fault(p, exc)


def _stack(rows: list[np.ndarray]) -> np.ndarray:
    """Stack equal-length vectors into a C-contiguous (n, width) matrix (width may be 0)."""
    return np.ascontiguousarray(np.stack(rows).reshape(len(rows), -1))


def _indexes(e1, u, u_drive, u_limit):
    """Indexes of many equal-length runs at once (rows), exactly as RunResult.metrics."""
    return all_indexes(e1, u, u_drive, np.asarray(u_limit)[:, None])


def simulate_batch(
    runs: Sequence[RunSpec],
    *,
    workers: int | None = None,
    keep_logs: bool = False,
    progress: Callable[[int], None] | None = None,
    reduce: Callable[[Window], Mapping[str, np.ndarray]] | None = None,
    on_plugin_fault: str = "raise",
) -> BatchResult:
    """Simulate many closed-loop runs on ``workers`` threads (None: all cores).

    Parameters
    ----------
    runs : sequence of RunSpec
        The runs; they may differ in controller (class, gains, model, observer: runs
        that share a controller class and observer share lanes), scenario, rig (plant,
        sensor, timing) and seed.
    workers : int, optional
        Threads to use; None uses every core (``os.cpu_count()``).
    keep_logs : bool
        Also return each run's full log (23 float64 columns per sample: memory grows as
        runs x samples x 184 bytes).
    progress : callable, optional
        Called with the number of runs finished so far, after each chunk.
    reduce : callable, optional
        Extra per-run scalars: called once per chunk with its :class:`Window`, returns
        ``{name: array of one value per run}``; each name becomes a table column (NaN for
        a diverged run). The logs it reads are dropped with the chunk unless
        ``keep_logs``, so a reduction costs no memory beyond one chunk.
    on_plugin_fault : {"raise", "flag"}
        A plug-in whose step indexes outside its arrays or raises: ``"raise"`` a
        :class:`~ehakit.PluginError` naming the run, the plug-in and the slot (default);
        ``"flag"`` the run in the table (and ``faults``) and finish the others.

    Returns
    -------
    BatchResult
        The table of indexes (one row per run, in order) and the logs if asked for.
        Each row equals ``simulate(...).metrics()`` of the same run bit for bit.

    Examples
    --------
    Ten PID runs on plants whose friction ``Af`` varies by ±20 %, on a 2-s fast sine:

    >>> import numpy as np
    >>> import ehakit as ek
    >>> rig, pid = ek.load_rig(), ek.make_controller("pid")
    >>> short = ek.load_scenario("fast-light").with_overrides({"duration": 2.0,
    ...                                                         "eval_window": 1.0})
    >>> runs = [ek.RunSpec(pid, short, rig.with_overrides({"plant.Af": af}))
    ...         for af in np.linspace(0.8, 1.2, 10) * rig.plant.Af]
    >>> table = ek.simulate_batch(runs).table
    >>> len(table), int(table["diverged"].sum())
    (10, 0)
    >>> single = ek.simulate(pid, short, runs[0].rig).metrics()["Me_deg"]
    >>> bool(table["Me_deg"][0] == single)      # a batch row equals the single run, bit for bit
    True
    """
    if on_plugin_fault not in ("raise", "flag"):
        raise ValueError(f"on_plugin_fault = {on_plugin_fault!r}: 'raise' or 'flag'")
    runs = list(runs)
    inputs = [prepare(r.controller, r.scenario, r.rig, r.seed) for r in runs]
    faults: dict[int, str] = {}
    n = len(runs)
    values = {name: np.full(n, np.nan) for name in INDEXES}
    diverged = np.zeros(n, dtype=bool)
    t_div = np.full(n, np.nan)
    reason = [""] * n
    logs: list[np.ndarray | None] = [None] * n
    extra: dict[str, np.ndarray] = {}

    # Group runs that can share lanes: same controller step and observer (the compiled
    # parts, with equal vector sizes), same sample count, period and substeps, and index
    # windows of equal length, so the indexes reduce row-wise.
    groups: dict[tuple, list[int]] = {}
    for i, p in enumerate(inputs):
        sizes = (p.controller.size, p.memory.size, p.observer.size, p.estimate.size)
        parts = p.parts or id(p.python)
        key = (p.n_steps, p.sample_time, p.substeps, p.n_steps - p.eval_start, parts, sizes)
        groups.setdefault(key, []).append(i)

    use = (os.cpu_count() or 1) if workers is None else max(1, int(workers))
    chunks = []
    for (n_steps, _, _, n_eval, _, _), members in groups.items():
        rows = n_steps if keep_logs else n_eval
        cols = len(FULL_COLUMNS) if keep_logs else len(METRIC_COLUMNS)
        # A chunk: a few lane groups per thread (progress is reported per chunk), at
        # most CHUNK_BYTES of log.
        per = min(CHUNK_GROUPS * use * LANES, CHUNK_BYTES // max(1, rows * cols * 8))
        per = max(use * LANES, per - per % (use * LANES))
        chunks += [(members[c0 : c0 + per], n_steps, n_eval) for c0 in range(0, len(members), per)]

    done = 0

    def finish(idx, n_steps, n_eval, started) -> None:
        """Wait for a started chunk; fill its rows of the table (and its logs)."""
        nonlocal done
        out, status, k_end, futures = started
        chunk = [inputs[i] for i in idx]
        for g, f in enumerate(futures):
            try:
                f.result()
            except Exception:
                lanes = range(g * LANES, min((g + 1) * LANES, len(idx)))
                if chunk[lanes[0]].guard is None:
                    raise  # ehakit's own parts: a bug of ehakit's
                _isolate(chunk, lanes, keep_logs, out, status, k_end, idx, faults)
                if on_plugin_fault == "raise":
                    i = min(faults)
                    raise PluginError(
                        f"run {i} ({runs[i].controller.name}, {runs[i].scenario.name}): {faults[i]}"
                    ) from None
        ok = status == 0
        if keep_logs:
            w = slice(n_steps - n_eval, None)
            e1 = out[:, w, COL["theta"]] - out[:, w, COL["ref"]]
            u = out[:, w, COL["u"]]
            ud = out[:, w, COL["u_drive"]]
        else:
            e1, u, ud = out[:, :, 0], out[:, :, 1], out[:, :, 2]
        got = _indexes(e1, u, ud, [p.u_limit for p in chunk])
        if reduce is not None:
            names = FULL_COLUMNS if keep_logs else METRIC_COLUMNS
            window = Window(
                runs=[runs[i] for i in idx],
                columns={name: out[:, :, c] for c, name in enumerate(names)},
                first_sample=np.array([0 if keep_logs else p.eval_start for p in chunk]),
                sample_time=chunk[0].sample_time,
                finished=ok,
            )
            for name, column in reduce(window).items():
                target = extra.setdefault(name, np.full(n, np.nan))
                target[idx] = np.where(ok, np.asarray(column, dtype=float), np.nan)
        for j, i in enumerate(idx):
            if ok[j]:
                for name in INDEXES:
                    values[name][i] = got[name][j]
            elif status[j] == PLUGIN_FAULT:
                diverged[i] = True
                reason[i] = faults[i]
            else:
                diverged[i] = True
                t_div[i] = k_end[j] * chunk[j].sample_time
                reason[i] = failure_message(int(status[j]), chunk[j])
            if keep_logs:
                # A failed run logged rows 0..k_end-1 (row k_end-1 is the sample whose
                # integration broke the state).
                keep = chunk[j].n_steps if ok[j] else int(k_end[j])
                logs[i] = out[j, :keep].copy()
        done += len(idx)
        if progress is not None:
            progress(done)

    # A pipeline: while the threads run one chunk, this thread packs the next and reduces
    # the one before, so the cores never wait for Python. Chunks finish in order.
    with ThreadPoolExecutor(max_workers=use) as pool:
        in_flight: list = []
        try:
            for idx, n_steps, n_eval in chunks:
                started = _start_chunk(pool, [inputs[i] for i in idx], keep_logs)
                in_flight.append((idx, n_steps, n_eval, started))
                if len(in_flight) > 1:
                    finish(*in_flight.pop(0))
            while in_flight:
                finish(*in_flight.pop(0))
        except BaseException:
            for *_, (_, _, _, futures) in in_flight:  # Ctrl-C: drop queued lane groups
                for f in futures:
                    f.cancel()
            raise

    table = pd.DataFrame(
        {
            "run": np.arange(n, dtype=np.int64),
            "controller": [r.controller.name for r in runs],
            "scenario": [r.scenario.name for r in runs],
            "seed": np.array([r.seed for r in runs], dtype=np.int64),
            "diverged": diverged,
            "diverge_time": t_div,
            "reason": reason,
            **values,
            **extra,
        }
    )
    return BatchResult(
        table=table,
        logs=cast(list[np.ndarray], logs) if keep_logs else None,
        faults=faults,
    )


__all__ = ["PLUGIN_FAULT", "BatchResult", "RunSpec", "Window", "simulate_batch"]
