"""The run log: one row per executed tick, written to disk in chunks that survive a crash.

``DIR/log.parquet`` is a Parquet *dataset directory*: one file per chunk
(``part-00000.parquet``, ...). Each chunk is written to a hidden temporary file, flushed,
fsynced and renamed into place, so every file that exists is complete and readable
(a rename is atomic); a SIGKILL loses only the rows not yet handed to the writer (at
most one chunk, ``chunk_rows`` ticks) and, during the few ms a chunk is being written,
that chunk. Read it with ``pandas.read_parquet("DIR/log.parquet")`` or
``pyarrow.dataset.dataset(...)``; both skip the hidden temporary files.

Columns: ``k`` grid tick, ``t`` [s] grid time since the run started, ``ref`` [rad]
reference (null while not armed), ``y`` [rad] measured angle (null on a tick without a
reading), ``u`` [rad/s] command written, ``u_ctrl`` [rad/s] controller output before the
supervisor (null while not armed), ``state`` (0 DISARMED, 1 ARMED, 2 FAULTED),
``skipped`` deadlines missed before the tick, ``lateness_ms`` how late the tick started
after its grid deadline (after the pacer's spin; always under one period),
``wake_ms`` how late the OS woke the loop from its sleep before the tick (before the
spin; null if the loop did not sleep), ``send_ms`` the time from the tick's grid deadline
to the command being handed to the hardware, and ``p1``, ``p2`` [Pa abs] when the rig
measures pressure. No NaN is written: missing values are nulls.
"""

from __future__ import annotations

import os
import queue
import threading
from pathlib import Path

import numpy as np

LOG_NAME = "log.parquet"
COLUMNS = (
    "k", "t", "ref", "y", "u", "u_ctrl", "state", "skipped", "lateness_ms", "wake_ms", "send_ms",
    "p1", "p2",
)  # fmt: skip
_DTYPES = {"k": np.int64, "state": np.int8, "skipped": np.int32}


class ChunkLog:
    """Rows appended one tick at a time into preallocated arrays; full chunks go to ``sink``.

    ``sink(columns: dict[str, np.ndarray])`` receives each chunk (a copy it may keep).
    ``pressure`` says whether the p1/p2 columns exist.
    """

    def __init__(self, sink, chunk_rows: int = 500, pressure: bool = False):
        self.sink = sink
        self.chunk_rows = chunk_rows
        self.columns = COLUMNS if pressure else COLUMNS[:-2]
        self._buf = {c: np.zeros(chunk_rows, _DTYPES.get(c, np.float64)) for c in self.columns}
        self._cols = tuple(self._buf[c] for c in self.columns)
        self.n = 0  # rows in the current chunk
        self.rows = 0  # rows handed to the sink

    def append(self, *row) -> None:
        """One row, in :attr:`columns` order."""
        i = self.n
        for col, value in zip(self._cols, row, strict=False):
            col[i] = value
        self.n = i + 1
        if self.n == self.chunk_rows:
            self.flush()

    def flush(self) -> None:
        """Hand the rows collected so far to the sink."""
        if self.n == 0:
            return
        self.sink({c: self._buf[c][: self.n].copy() for c in self.columns})
        self.rows += self.n
        self.n = 0


class ParquetChunks:
    """A sink writing each chunk as one Parquet file in a dataset directory, off the loop's
    thread (pyarrow releases the GIL while it encodes and writes)."""

    def __init__(self, directory: Path):
        import pyarrow as pa
        import pyarrow.parquet as pq

        # Warm pyarrow here: a first-time import or set-up in the writer thread holds the
        # GIL for milliseconds and would stall the loop.
        pq.write_table(self._table({"x": np.zeros(2)}), pa.BufferOutputStream())
        from ehakit.outdir import ensure_dir

        self.directory = ensure_dir(directory)
        self._queue: queue.Queue = queue.Queue()
        self._index = 0
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._work, name="ehakit-log", daemon=True)
        self._thread.start()

    def __call__(self, chunk: dict[str, np.ndarray]) -> None:
        self._queue.put(chunk)

    def _work(self) -> None:
        while True:
            chunk = self._queue.get()
            if chunk is None:
                return
            try:
                self._write(chunk)
            except BaseException as exc:  # reported by close(); the loop must not die
                self.error = exc

    def _write(self, chunk: dict[str, np.ndarray]) -> None:
        import pyarrow.parquet as pq

        from ehakit.outdir import atomic_path

        table = self._table(chunk)
        name = f"part-{self._index:05d}.parquet"
        # A hidden temporary, recorded by the output folder, then renamed into place.
        with atomic_path(self.directory / name) as tmp, open(tmp, "wb") as fh:
            pq.write_table(table, fh)
            fh.flush()
            os.fsync(fh.fileno())
        self._index += 1

    @staticmethod
    def _table(chunk: dict[str, np.ndarray]):
        import pyarrow as pa

        arrays = {
            name: pa.array(v, mask=np.isnan(v)) if v.dtype.kind == "f" else pa.array(v)
            for name, v in chunk.items()
        }
        return pa.table(arrays)

    def close(self) -> None:
        """Write what is queued and stop the writer; raise the first write error."""
        self._queue.put(None)
        self._thread.join()
        if self.error is not None:
            raise OSError(f"writing {self.directory}: {self.error}") from self.error


class MemoryChunks:
    """A sink that keeps the chunks in memory (dry runs and tests)."""

    def __init__(self):
        self.chunks: list[dict[str, np.ndarray]] = []

    def __call__(self, chunk: dict[str, np.ndarray]) -> None:
        self.chunks.append(chunk)

    def column(self, name: str) -> np.ndarray:
        """One column over all chunks."""
        if not self.chunks:
            return np.zeros(0)
        return np.concatenate([c[name] for c in self.chunks])

    def close(self) -> None:
        """Nothing to release."""


def read_log(directory: Path):
    """The log of a run directory (or a log.parquet directory) as a pandas DataFrame."""
    import pandas as pd

    path = Path(directory)
    if path.name != LOG_NAME:
        path = path / LOG_NAME
    return pd.read_parquet(path).sort_values("k", kind="stable").reset_index(drop=True)
