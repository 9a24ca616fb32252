"""The study's output folder: manifest, one Parquet file per chunk, atomic writes, resume.

Layout::

    DIR/manifest.json          what the study is (fingerprint, counts, resolved spec)
    DIR/spec.toml              a copy of the spec as given
    DIR/chunks/chunk-000042.parquet   rows of chunk 42 (written once, never rewritten)
    DIR/summary.json, ...      derived outputs (rewritten on every completion)

A chunk is written to a hidden temporary name in ``chunks/``, flushed and fsync'd, then
renamed over its final name (atomic on POSIX) and the directory fsync'd: a writer killed at
any moment leaves either no file or a complete one. The folder follows the output-folder
rule of :mod:`ehakit.outdir` (:func:`open_study_folder`): never overwritten without
``force``, and ``force`` deletes only what ehakit wrote; ``resume`` needs the same study
fingerprint and skips the finished chunks.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import time
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ehakit import __version__, jsonio
from ehakit.outdir import (
    LOCK_FILE,
    OutputFolderError,
    adopt,
    atomic_path,
    check_output,
    ensure_dir,
    output_folder,
    read_record,
)
from ehakit.study.design import Study

FORMAT = 1
_CHUNK = re.compile(r"^chunk-(\d+)\.parquet$")
LOCK = LOCK_FILE
#: Top-level names a study writes (the output-folder rule's ``planned``).
STUDY_OUTPUTS = ("manifest.json", "spec.toml", "chunks", "summary.json", "summary.csv",
                 "worst", "figures", "sweep.csv")  # fmt: skip


class StudyFolderError(OutputFolderError):
    """The output folder cannot be used as asked (exists, differs, is locked)."""


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a synced temporary file and an atomic rename (recorded
    by the output folder, :func:`ehakit.outdir.atomic_path`)."""
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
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

        Call it inside :func:`open_study_folder`, which applies the output-folder rule
        (what ``force`` deletes). Raises :class:`StudyFolderError` if ``resume`` meets no
        study or a different one.
        """
        if resume and force:
            raise StudyFolderError("--resume and --force exclude each other")
        if self.root.exists() and not self.root.is_dir():
            raise StudyFolderError(f"{self.root} exists and is not a folder")
        if resume:
            if not self.manifest_path.is_file():
                raise StudyFolderError(
                    f"nothing to resume: {self.root} holds no study (no manifest.json)"
                )
            manifest = self.manifest()
            if manifest.get("fingerprint") != study.fingerprint():
                raise StudyFolderError(
                    f"{self.root} holds a different study (its spec, rig, scenarios or "
                    "the ehakit version changed); use --force to start it again"
                )
            ensure_dir(self.chunks)
            self._clean_temporaries()
            return
        if self.manifest_path.exists():  # the output-folder rule removed an earlier one
            raise StudyFolderError(
                f"{self.root} already holds a study; use --resume to continue it or "
                "--force to replace it"
            )
        ensure_dir(self.chunks)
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
        atomic_write_bytes(self.manifest_path, jsonio.dumps(manifest).encode())

    def manifest(self) -> dict:
        """The parsed ``manifest.json``."""
        try:
            return json.loads(self.manifest_path.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise StudyFolderError(f"{self.manifest_path}: unreadable manifest: {exc}") from None

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold an exclusive lock on the folder (released even if the process is killed).

        The lock file is ``DIR/.ehakit.lock``.
        """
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
                damaged = path.with_name(path.name + ".damaged")
                path.rename(damaged)
                adopt(damaged)  # still ehakit's file, under its new name
                continue
            done.add(int(match.group(1)))
        return done

    def write_chunk(self, chunk: int, table: pa.Table) -> Path:
        """Write ``table`` as ``chunk`` atomically; returns the final path."""
        final = self.chunk_path(chunk)
        with atomic_path(final) as tmp, open(tmp, "wb") as fh:
            pq.write_table(table, fh, compression="zstd")
            fh.flush()
            os.fsync(fh.fileno())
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


@contextlib.contextmanager
def open_study_folder(
    root: str | Path, kind: str, *, force: bool = False, resume: bool = False
) -> Iterator[StudyFolder]:
    """Lock ``root`` and open it under the output-folder rule for a ``kind`` study.

    Everything written under :data:`STUDY_OUTPUTS` inside the block is recorded as
    ehakit's; ``force`` first deletes what an earlier run recorded (and nothing else).
    """
    if resume and force:
        raise StudyFolderError("--resume and --force exclude each other")
    if resume and not (Path(root) / "manifest.json").is_file():
        raise StudyFolderError(f"nothing to resume: {root} holds no study (no manifest.json)")
    if not (resume or force):
        _refuse_interrupted(Path(root), kind)
    try:
        check_output(root, kind, force=force, resume=resume, planned=STUDY_OUTPUTS,
                     can_resume=True)  # fmt: skip
    except StudyFolderError:
        raise
    except OutputFolderError as exc:
        raise StudyFolderError(str(exc)) from None
    folder = StudyFolder(root)
    with (
        folder.lock(),
        output_folder(
            root, kind, force=force, resume=resume, planned=STUDY_OUTPUTS, can_resume=True
        ),  # fmt: skip
    ):
        yield folder


def _refuse_interrupted(root: Path, kind: str) -> None:
    """An interrupted study is continued (``--resume``) or replaced (``--force``), never
    replaced by another spec silently: say how to do either, with the finished count."""
    import shlex

    record = read_record(root) if root.is_dir() else None
    folder = StudyFolder(root)
    if record is None or record.complete or not folder.manifest_path.is_file():
        return
    n = folder.manifest().get("n_chunks", "?")
    done = len(list(folder.chunks.glob("chunk-*.parquet"))) if folder.chunks.is_dir() else 0
    spec = shlex.quote(str(root / "spec.toml"))
    raise StudyFolderError(
        f"{root} holds an interrupted `ehakit {record.command}` study ({done} of {n} chunks "
        f"finished); continue it with `ehakit {record.command} {spec} --out "
        f"{shlex.quote(str(root))} --resume`, or start over with --force (which deletes "
        "the files ehakit wrote there, finished chunks included, and keeps yours)"
    )


def read_results(root: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    """The result table of the study in ``root`` (one row per run, in run order)."""
    folder = StudyFolder(root)
    if not folder.manifest_path.is_file():
        raise StudyFolderError(f"{root} is not a study folder (no manifest.json)")
    return folder.read(columns)
