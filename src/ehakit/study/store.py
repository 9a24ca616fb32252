"""The study's output folder: manifest, one Parquet file per chunk, atomic writes, resume.

Layout::

    DIR/manifest.json          what the study is (fingerprint, counts, resolved spec)
    DIR/spec.toml              a copy of the spec as given
    DIR/chunks/chunk-000042.parquet   rows of chunk 42 (written once, never rewritten)
    DIR/summary.json, ...      derived outputs (rewritten on every completion)

A chunk is written to a hidden temporary name in ``chunks/``, flushed and fsync'd, then
renamed over its final name (atomic on POSIX) and the directory fsync'd: a writer killed at
any moment leaves either no file or a complete one. A folder is never overwritten without
``force``; ``resume`` needs the same study fingerprint and skips the finished chunks.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
import time
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ehakit import __version__
from ehakit.params.spec import ParameterError
from ehakit.study.spec import Study

FORMAT = 1
_CHUNK = re.compile(r"^chunk-(\d+)\.parquet$")
LOCK = ".lock"


class StudyFolderError(ParameterError):
    """The output folder cannot be used as asked (exists, differs, is locked)."""


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a synced temporary file and an atomic rename."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


class StudyFolder:
    """An output folder of one study (see the module docstring for the layout)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.chunks = self.root / "chunks"
        self.manifest_path = self.root / "manifest.json"

    # ------------------------------------------------------------------ creation
    def prepare(
        self,
        study: Study,
        *,
        resume: bool = False,
        force: bool = False,
        spec_text: str | None = None,
    ) -> None:
        """Make the folder ready for ``study`` (call while holding :meth:`lock`).

        Raises :class:`StudyFolderError` if the folder holds anything and neither flag
        allows it, if ``resume`` meets a different study, or if ``force`` would delete a
        folder that is not a study folder.
        """
        if resume and force:
            raise StudyFolderError("--resume and --force exclude each other")
        if self.root.exists() and not self.root.is_dir():
            raise StudyFolderError(f"{self.root} exists and is not a folder")
        content = [p for p in self.root.iterdir() if p.name != LOCK] if self.root.exists() else []
        if content:
            if not self.manifest_path.is_file():
                raise StudyFolderError(
                    f"{self.root} is not empty and holds no study (no manifest.json); "
                    "refusing to write into or delete it, even with --force"
                )
            if force:
                for path in content:
                    if path.is_dir() and not path.is_symlink():
                        shutil.rmtree(path)
                    else:
                        path.unlink()
            elif resume:
                manifest = self.manifest()
                if manifest.get("fingerprint") != study.fingerprint():
                    raise StudyFolderError(
                        f"{self.root} holds a different study (its spec, rig, scenarios or "
                        "the ehakit version changed); use --force to start it again"
                    )
                self.chunks.mkdir(exist_ok=True)
                self._clean_temporaries()
                return
            else:
                raise StudyFolderError(
                    f"{self.root} already holds a study; use --resume to continue it or "
                    "--force to delete it and start again"
                )
        self.chunks.mkdir(parents=True, exist_ok=True)
        if spec_text is not None:
            atomic_write_bytes(self.root / "spec.toml", spec_text.encode())
        manifest = {
            "format": FORMAT,
            "kind": study.kind,
            "name": study.name,
            "fingerprint": study.fingerprint(),
            "ehakit_version": __version__,
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "n_points": study.n_points,
            "n_runs": study.n_runs,
            "n_chunks": study.n_chunks,
            "chunk_size_points": study.chunk_size,
            "columns": list(study.columns),
            "study": study.to_dict(),
        }
        # The manifest last: a folder with one is a complete study folder.
        atomic_write_bytes(self.manifest_path, json.dumps(manifest, indent=2).encode())

    def manifest(self) -> dict:
        """The parsed ``manifest.json``."""
        try:
            return json.loads(self.manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise StudyFolderError(f"{self.manifest_path}: unreadable manifest: {exc}") from None

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold an exclusive lock on the folder (released even if the process is killed).

        The lock file ``DIR/.lock`` is only created in a new, empty or study folder.
        """
        if (
            self.root.is_dir()
            and not self.manifest_path.is_file()
            and any(p.name != LOCK for p in self.root.iterdir())
        ):
            raise StudyFolderError(
                f"{self.root} is not empty and holds no study (no manifest.json); "
                "refusing to write into or delete it, even with --force"
            )
        self.root.mkdir(parents=True, exist_ok=True)
        fh = open(self.root / LOCK, "w")  # noqa: SIM115
        try:
            try:
                fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise StudyFolderError(f"{self.root} is in use by another ehakit run") from None
            yield
        finally:
            fh.close()

    def _clean_temporaries(self) -> None:
        for tmp in self.chunks.glob(".chunk-*.tmp"):
            tmp.unlink(missing_ok=True)

    # ------------------------------------------------------------------ chunks
    def chunk_path(self, chunk: int) -> Path:
        """Final path of ``chunk``."""
        return self.chunks / f"chunk-{chunk:06d}.parquet"

    def finished(self) -> set[int]:
        """Chunks on disk whose Parquet footer reads (what ``resume`` skips).

        A file that cannot be read (which the atomic writes never leave, but a damaged disk
        might) is renamed to ``*.damaged`` and its chunk is computed again.
        """
        done = set()
        if not self.chunks.is_dir():
            return done
        for path in self.chunks.iterdir():
            match = _CHUNK.match(path.name)
            if not match:
                continue
            try:
                pq.read_metadata(path)
            except (OSError, pa.ArrowException):
                path.rename(path.with_name(path.name + ".damaged"))
                continue
            done.add(int(match.group(1)))
        return done

    def write_chunk(self, chunk: int, table: pa.Table) -> Path:
        """Write ``table`` as ``chunk`` atomically; returns the final path."""
        final = self.chunk_path(chunk)
        tmp = self.chunks / f".{final.name}.{os.getpid()}.tmp"
        with open(tmp, "wb") as fh:
            pq.write_table(table, fh, compression="zstd")
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, final)
        _fsync_dir(self.chunks)
        return final

    def chunk_files(self) -> list[Path]:
        """Finished chunk files in chunk order."""
        files = [p for p in self.chunks.iterdir() if _CHUNK.match(p.name)]
        return sorted(files, key=lambda p: int(_CHUNK.match(p.name).group(1)))

    def read_arrow(self, columns: list[str] | None = None) -> pa.Table:
        """Rows of all finished chunks in run order, as one Arrow table (``columns`` only)."""
        tables = [pq.read_table(p, columns=columns) for p in self.chunk_files()]
        if not tables:
            raise StudyFolderError(f"{self.root} has no finished chunks")
        return pa.concat_tables(tables)

    def read(self, columns: list[str] | None = None) -> pd.DataFrame:
        """Rows of all finished chunks in run order (nulls read back as NaN / None)."""
        return self.read_arrow(columns).to_pandas()


def read_results(root: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    """The result table of the study in ``root`` (one row per run, in run order)."""
    folder = StudyFolder(root)
    if not folder.manifest_path.is_file():
        raise StudyFolderError(f"{root} is not a study folder (no manifest.json)")
    return folder.read(columns)
