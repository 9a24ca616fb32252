"""Running a study's chunks: locally on the batch engine's threads, or on a Dask cluster.

Either way the unit of work is :func:`ehakit.study.runs.run_chunk` (study, chunk number),
and the main process writes each returned chunk to the output folder as soon as it
arrives, so memory holds at most a few chunks whatever the number of runs.

- **Local**: chunk after chunk in this process; each chunk's runs are spread over
  ``workers`` threads by :func:`ehakit.sim.batch.simulate_batch` (numba releases the GIL).
- **Dask** (``scheduler`` address, or ``DASK_SCHEDULER_ADDRESS``): chunks are submitted to
  a ``dask.distributed`` client, at most two per worker thread in flight, each with
  ``retries``. A task carries only the study (a few kB) and its chunk number and returns
  its rows (about 200 bytes per run). A worker that dies costs only its chunks, which the
  scheduler runs again elsewhere; a chunk's rows do not depend on where it ran.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehakit.params.spec import ParameterError
from ehakit.study.design import Study
from ehakit.study.runs import chunk_points, run_chunk
from ehakit.study.store import StudyFolder, open_study_folder

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"
RETRIES = 2

Progress = Callable[[int, int], None]


@dataclass
class ExecutionReport:
    """What one invocation did: chunks computed and skipped, wall time [s], where it ran."""

    folder: StudyFolder
    computed: list[int] = field(default_factory=list)
    skipped: list[int] = field(default_factory=list)
    seconds: float = 0.0
    backend: str = "local"
    runs_computed: int = 0

    @property
    def rate(self) -> float:
        """Runs per second of wall time in this invocation."""
        return self.runs_computed / self.seconds if self.seconds > 0 else 0.0


def scheduler_address(scheduler: str | None) -> str | None:
    """The explicit address, else ``$DASK_SCHEDULER_ADDRESS``, else None (run locally)."""
    return scheduler or os.environ.get(SCHEDULER_ENV) or None


def check_scheduler(address: str | None) -> None:
    """Refuse a Dask scheduler address that is not ``[tcp|tls|inproc|ucx|ws|wss]://HOST:PORT``.

    Checked before anything is written; ``$DASK_SCHEDULER_ADDRESS`` is named when it is
    the source.
    """
    if address is None:
        return
    import re

    source = "--scheduler" if os.environ.get(SCHEDULER_ENV) != address else f"${SCHEDULER_ENV}"
    ok = re.fullmatch(
        r"(tcp|tls|ucx|ws|wss)://(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.\-]+):\d{1,5}|inproc://\S+",
        address.strip(),
    )
    if not ok:
        raise ParameterError(
            f"{source} {address!r} is not a Dask scheduler address; expected "
            "tcp://HOST:PORT (e.g. tcp://127.0.0.1:8786)"
        )
    if not address.startswith("inproc") and not 0 < int(address.rsplit(":", 1)[1]) < 65536:
        raise ParameterError(f"{source} {address!r}: port must be in 1..65535")


def _runs_in(study: Study, chunk: int) -> int:
    start, stop = chunk_points(study, chunk)
    return (stop - start) * study.runs_per_point


def execute_study(
    study: Study,
    out: str | Path,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    resume: bool = False,
    force: bool = False,
    spec_text: str | None = None,
    progress: Progress | None = None,
    on_chunk: Callable[[int], None] | None = None,
    folder: StudyFolder | None = None,
) -> ExecutionReport:
    """Run every unfinished chunk of ``study`` into the folder ``out``.

    Parameters
    ----------
    study : Study
        A validated study (:func:`ehakit.study.load_study`).
    out : path
        Output folder; must be new or empty unless ``resume`` or ``force``.
    workers : int, optional
        Local engine threads (None: all cores). Ignored on Dask, where each worker thread
        runs one chunk on one engine thread.
    scheduler : str, optional
        Dask scheduler address (``tcp://host:8786``); default ``$DASK_SCHEDULER_ADDRESS``.
    client : distributed.Client, optional
        An existing Dask client (takes precedence over ``scheduler``).
    resume, force : bool
        Continue the study already in ``out`` (skipping its finished chunks), or delete it.
    spec_text : str, optional
        The spec file's text, copied to ``out/spec.toml``.
    progress : callable, optional
        ``progress(runs_done, runs_total)`` after each chunk (finished ones count as done).
    on_chunk : callable, optional
        Called with the chunk number after each chunk is safely on disk.
    folder : StudyFolder, optional
        The folder ``out`` already opened with :func:`~ehakit.study.store.open_study_folder`
        (so later outputs are recorded too); else it is opened here.
    """
    address = None if client is not None else scheduler_address(scheduler)
    check_scheduler(address)
    if folder is None:
        with open_study_folder(out, study.kind, force=force, resume=resume) as opened:
            return execute_study(
                study, out, workers=workers, scheduler=scheduler, client=client,
                resume=resume, force=force, spec_text=spec_text, progress=progress,
                on_chunk=on_chunk, folder=opened,
            )  # fmt: skip
    report = ExecutionReport(folder=folder, backend="dask" if (client or address) else "local")
    folder.prepare(study, resume=resume, force=force, spec_text=spec_text)
    finished = folder.finished()
    todo = (c for c in range(study.n_chunks) if c not in finished)  # lazily: no list of 1e8
    report.skipped = sorted(finished)
    done = sum(_runs_in(study, c) for c in finished)
    if progress is not None:
        progress(done, study.n_runs)

    def store(chunk: int, table) -> None:
        nonlocal done
        folder.write_chunk(chunk, table)
        report.computed.append(chunk)
        report.runs_computed += table.num_rows
        done += table.num_rows
        if progress is not None:
            progress(done, study.n_runs)
        if on_chunk is not None:
            on_chunk(chunk)

    start = time.perf_counter()
    if report.backend == "local":
        for chunk in todo:
            store(chunk, run_chunk(study, chunk, threads=workers))
    else:
        _run_dask(study, todo, store, client=client, address=address)
    report.seconds = time.perf_counter() - start
    return report


def _run_dask(study: Study, todo: Iterable[int], store, *, client=None, address=None) -> None:
    """Submit ``todo`` chunks to Dask with a bounded window; store results as they come."""
    try:
        from distributed import Client, as_completed
    except ImportError:  # pragma: no cover - depends on the installation
        raise ParameterError(
            "running on a Dask cluster needs dask.distributed: pip install 'ehakit[dask]'"
        ) from None
    own = client is None
    if own:
        try:
            client = Client(address, timeout="30s")
        except OSError as exc:
            raise ParameterError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    try:
        threads = max(1, sum(client.nthreads().values()))
        window = 2 * threads
        tag = study.fingerprint()[:16]
        queue = iter(todo)
        chunk_of: dict[str, int] = {}

        def submit(chunk: int):
            key = f"ehakit-study-{tag}-chunk-{chunk}"
            chunk_of[key] = chunk
            return client.submit(run_chunk, study, chunk, 1, key=key, retries=RETRIES)

        running = as_completed()
        for _ in range(window):
            chunk = next(queue, None)
            if chunk is None:
                break
            running.add(submit(chunk))
        for future in running:
            chunk = chunk_of.pop(future.key)
            try:
                table = future.result()
            except Exception:
                for other in list(running.futures):
                    other.cancel()
                raise
            future.release()
            store(chunk, table)
            nxt = next(queue, None)
            if nxt is not None:
                running.add(submit(nxt))
    finally:
        if own:
            client.close()
