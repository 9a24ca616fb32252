"""The one output-folder rule of every ehakit command that writes a folder (``--out``).

- ``--out`` that is a file, ``/`` or a system folder, or that cannot be written or created
  (a parent is a file, no permission, a read-only or pseudo file system): refused before
  anything runs.
- A new or empty folder is used as is.
- A folder that holds anything is refused without ``--force`` (or the command's
  ``--resume``). One exception: a folder whose last run of the *same* command was
  interrupted, if that command cannot resume (``reproduce``, ``analyze``, ``identify``):
  the next run replaces the files that run wrote, without ``--force``. A command that can
  resume (studies, ``tune``, ``calibrate``) keeps its finished work until ``--resume``
  continues it or ``--force`` starts over; ``--resume`` on a folder that holds no run of
  that command is refused ("nothing to resume").
- ``--force`` replaces only what ehakit wrote there. Every file is recorded **as it is
  written**: a writer writes a hidden temporary sibling, the folder's journal
  (``OUT/.ehakit-files.journal``, one JSON line per event) records the final name with the
  file's size and modification time, and only then is the temporary renamed into place
  (:func:`atomic_path`). So a run killed at any moment leaves every file it wrote on
  record, and a file is ehakit's only if the record matches it: a file a user wrote, or
  changed after ehakit wrote it, is never deleted. ``OUT/ehakit-files.json`` (the
  manifest) holds the consolidated list when the run ends.
- A file that ehakit would write (a top-level name it writes, or any file inside such a
  folder) that is not ehakit's is refused by name, even with ``--force``.

Use it as a context manager around the writing part of a command::

    check_output(out, "analyze", force=force)           # before the long computation
    with output_folder(out, "analyze", force=force, planned=("report.md", "figures")):
        write_text(out / "report.md", text)            # recorded, then renamed into place
        with atomic_path(out / "figures" / "a.png") as tmp:
            fig.savefig(tmp)                           # any writer, through a temporary

:func:`atomic_path` also works outside an open folder (then it only makes the write
atomic), so library functions use it unconditionally.
"""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
import threading
import time
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ehakit.params.spec import ParameterError

MANIFEST = "ehakit-files.json"
#: The append-only record of the current run (consolidated into the manifest at its end).
JOURNAL = ".ehakit-files.journal"
#: A command's lock file (the study's): never counted as content, never deleted.
LOCK_FILE = ".ehakit.lock"
FORMAT = 2
#: What a temporary file written by :func:`atomic_path` is called: ``.NAME.ehakit-tmp-...``.
TMP_MARK = ".ehakit-tmp-"
_OWN = (MANIFEST, JOURNAL, LOCK_FILE)
#: Folders no command writes into (``/`` itself, system software and pseudo file systems).
SYSTEM_FOLDERS = ("/bin", "/boot", "/dev", "/etc", "/lib", "/lib32", "/lib64", "/libx32",
                  "/proc", "/sbin", "/sys", "/usr")  # fmt: skip


class OutputFolderError(ParameterError):
    """``--out`` cannot be used as asked (a file, not creatable, not empty, foreign file)."""


class UnrecordedFileWarning(RuntimeWarning):
    """A file appeared under a command's planned names without being recorded: written
    without :func:`atomic_path` (a bug in that writer; the file counts as the user's)."""


# ----------------------------------------------------------------------------- checks
def _system_folder(path: Path) -> str | None:
    """The system folder ``path`` is or lies in (``/`` included), else None."""
    resolved = Path(os.path.realpath(path))
    if resolved == Path(resolved.anchor):
        return str(resolved)
    for top in SYSTEM_FOLDERS:
        if resolved == Path(top) or Path(top) in resolved.parents:
            return top
    return None


def _nearest_existing(path: Path) -> Path:
    parent = path
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    return parent


def _probe_writable(folder: Path) -> bool:
    """Can a file be created in ``folder`` (a real try: ``os.access`` says yes to root even
    on read-only or pseudo file systems)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".ehakit-probe-", dir=folder)
    except OSError:
        return False
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(name)
    return True


def check_location(path: str | Path, option: str, *, is_file: bool = False) -> None:
    """Refuse ``path`` (a folder to write, or with ``is_file`` a file) that is ``/``, a
    system folder or inside one, or that cannot be written or created. Changes nothing."""
    path = Path(path)
    system = _system_folder(path if not is_file else path.parent)
    if system is not None:
        if system == os.sep:
            where = "is the root folder"
        elif Path(os.path.realpath(path)) == Path(system):
            where = "is a system folder"
        else:
            where = f"lies in the system folder {system}"
        raise OutputFolderError(f"{option} {path} {where}; choose a folder of yours")
    target = path.parent if is_file else path
    existing = _nearest_existing(target)
    if not existing.is_dir():
        raise OutputFolderError(f"{option} {path}: cannot create it, {existing} is a file")
    if not _probe_writable(existing):
        what = "is not writable" if existing == target else f"cannot be created in {existing}"
        raise OutputFolderError(f"{option} {path} {what} (no permission or a read-only disk)")


# ----------------------------------------------------------------------------- records
def _identity(path: Path) -> list[int] | None:
    """What makes a file the one ehakit wrote: [size, mtime_ns] (None if absent)."""
    try:
        st = path.stat()
    except OSError:
        return None
    return [st.st_size, st.st_mtime_ns]


def _entries(root: Path) -> list[str]:
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.name not in _OWN)


def _walk(root: Path, top: Iterable[str]) -> set[str]:
    """Relative paths of the files under the top-level entries ``top`` of ``root``."""
    found: set[str] = set()
    for name in top:
        p = root / name
        if p.is_file() or p.is_symlink():
            found.add(name)
        elif p.is_dir():
            for dirpath, _, files in os.walk(p):
                rel = Path(dirpath).relative_to(root)
                found.update(str(rel / f) for f in files)
    return found


@dataclass
class Record:
    """What a folder's manifest and journal say: the last run's command, whether it
    completed, its planned names, ehakit's files (with their identities) and folders."""

    command: str | None = None
    complete: bool = True
    planned: tuple[str, ...] = ()
    files: dict[str, list[int] | None] = field(default_factory=dict)
    dirs: set[str] = field(default_factory=set)
    pending: set[str] = field(default_factory=set)
    appending: set[str] = field(default_factory=set)
    started: float = 0.0

    def owned(self, root: Path) -> set[str]:
        """ehakit's files that are still as it wrote them (a file a kill caught while
        ehakit appended to it counts too)."""
        return {rel for rel in self.files if self.owns(root, rel)}

    def owns(self, root: Path, rel: str) -> bool:
        """Is ``root / rel`` ehakit's file, as it wrote it."""
        if rel in self.appending:
            return (root / rel).is_file()
        ident, now = self.files.get(rel), _identity(root / rel)
        return now is not None and ident is not None and list(ident) == now


def read_record(root: Path) -> Record | None:
    """The manifest plus the journal of ``root`` (None if ehakit never wrote there)."""
    path, journal = root / MANIFEST, root / JOURNAL
    if not path.is_file() and not journal.is_file():
        return None
    rec = Record()
    if path.is_file():
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError, UnicodeDecodeError):
            raise OutputFolderError(
                f"{path} is damaged; move it away (ehakit then treats every file in "
                f"{root} as yours)"
            ) from None
        if not isinstance(data, dict) or not isinstance(data.get("files"), (list, dict)):
            raise OutputFolderError(f"{path} is not an ehakit manifest")
        rec.command = data.get("command")
        rec.complete = bool(data.get("complete", False))
        rec.planned = tuple(data.get("planned", ()))
        rec.dirs = set(data.get("dirs", ()))
        rec.started = float(data.get("started", 0.0))
        files = data["files"]
        if isinstance(files, dict):
            rec.files = {str(k): v for k, v in files.items()}
        else:
            # Format 1 (no identities): its list was saved after the files were written,
            # so a listed file not modified since the manifest was saved is ehakit's.
            saved = path.stat().st_mtime_ns
            for rel in files:
                ident = _identity(root / rel)
                if ident is not None and ident[1] <= saved:
                    rec.files[str(rel)] = ident
    if journal.is_file():
        rec.complete = False  # a journal exists only while a run writes
        for line in journal.read_text(errors="replace").splitlines():
            try:
                ev = json.loads(line)
            except ValueError:  # a line cut short by a kill
                continue
            op, rel = ev.get("op"), ev.get("path")
            if op == "file":
                rec.files[rel] = ev.get("id")  # its temporary stays pending: a kill may
                # have come before the rename
                rec.appending.discard(rel)
            elif op == "append":
                if rel in rec.files:
                    rec.appending.add(rel)
            elif op == "pending":
                rec.pending.add(rel)
            elif op == "dir":
                rec.dirs.add(rel)
            elif op == "gone":
                rec.files.pop(rel, None)
    return rec


# ----------------------------------------------------------------------------- the folder
_OPEN: list[OutputFolder] = []  # folders open in this process, any thread
_OPEN_LOCK = threading.RLock()


@dataclass
class OutputFolder:
    """An output folder being written by ``command`` (see the module docstring).

    ``planned`` names the top-level files and folders the command writes.
    ``can_resume``: the command has ``--resume`` (an interrupted run keeps its files until
    it is resumed or ``--force`` replaces it). ``replace_interrupted`` (commands that
    cannot resume): the next run replaces an interrupted run's files without ``--force``;
    False for outputs that are data in themselves (a rig run's log).
    """

    root: Path
    command: str
    planned: tuple[str, ...] = ()
    option: str = "--out"
    can_resume: bool = False
    replace_interrupted: bool = True
    record: Record = field(default_factory=Record)
    _was_complete: bool = False
    _before: set[str] = field(default_factory=set)
    _created: bool = False
    _wrote: bool = False
    _journal_fh: object = None

    # ------------------------------------------------------------------ checks
    def check(
        self, *, force: bool = False, resume: bool = False, accumulate: bool = False
    ) -> Record | None:
        """Raise :class:`OutputFolderError` if this run may not write here; change nothing.

        ``resume``: continue the run in the folder (the command checks it is the same
        run). ``accumulate``: the folder collects several runs of the same command (e.g.
        one tuning per controller). Returns the previous record, if any.
        """
        root, opt = self.root, self.option
        if resume and force:
            raise OutputFolderError("--resume and --force exclude each other")
        if root.exists() and not root.is_dir():
            raise OutputFolderError(f"{opt} {root} exists and is not a folder")
        check_location(root, opt)
        prev = read_record(root) if root.is_dir() else None
        same = prev is not None and prev.command == self.command
        if resume and not same:
            held = (
                f"`ehakit {prev.command}`'s output" if prev else f"no `ehakit {self.command}` run"
            )
            raise OutputFolderError(
                f"nothing to resume: {opt} {root} holds {held}; start a new run without --resume"
            )
        content = _entries(root)
        if not content:
            return prev
        if prev is not None and not same and (resume or accumulate):
            raise OutputFolderError(
                f"{opt} {root} holds the output of `ehakit {prev.command}`, not of "
                f"`ehakit {self.command}`"
            )
        interrupted = same and not prev.complete
        if interrupted and self.can_resume and not (force or resume or accumulate):
            raise OutputFolderError(
                f"{opt} {root} holds an interrupted `ehakit {self.command}` run; continue it "
                "with --resume, or start over with --force (which deletes the files ehakit "
                "wrote there, finished work included, and keeps yours)"
            )
        replaceable = interrupted and self.replace_interrupted and not self.can_resume
        if not (force or replaceable or resume or (same and accumulate)):
            shown = ", ".join(content[:4]) + (", ..." if len(content) > 4 else "")
            hint = "--resume to continue a run there, " if self.can_resume else ""
            raise OutputFolderError(
                f"{opt} {root} is not empty ({shown}); use {hint}--force to replace the files "
                "ehakit wrote there (other files are kept), or choose a new folder"
            )
        # Resumed, accumulated or replaced: a file of the user's where ehakit writes is in
        # the way in every case (a resumed run rewrites its summaries at the end).
        owned = prev.owned(root) if prev else set()
        planned = set(self.planned) | (set(prev.planned) if same else set())
        for name in sorted(planned):
            if not (root / name).exists():
                continue
            foreign = sorted(_walk(root, [name]) - owned - (prev.pending if prev else set()))
            if foreign:
                raise OutputFolderError(
                    f"{opt} {root}: {root / foreign[0]} {_why(prev, foreign[0])}; move it away "
                    "(even --force replaces only files ehakit wrote)"
                )
        return prev  # resuming: the command checks that the run there is this one

    # ------------------------------------------------------------------ writing
    def open(
        self,
        *,
        force: bool = False,
        resume: bool = False,
        accumulate: bool = False,
        replace: Iterable[str] | None = None,
    ) -> OutputFolder:
        """Check, create the folder, and delete what the previous run wrote if it is to be
        replaced (``force`` or an interrupted run; only ``replace`` when given, else all).

        ``resume``/``accumulate`` keep the previous files (``replace`` still goes).
        """
        prev = self.check(force=force, resume=resume, accumulate=accumulate)
        owned = prev.owned(self.root) if prev else set()
        interrupted = prev is not None and not prev.complete
        self._created = not self.root.exists()
        self.root.mkdir(parents=True, exist_ok=True)
        keep_all = (resume or accumulate) and prev is not None
        if replace is not None:
            doomed = {r for r in owned if any(_under(r, x) for x in replace)}
        elif keep_all:
            doomed = set()
        elif force or interrupted:
            doomed = owned
        else:
            doomed = set()
        for rel in sorted(doomed | (prev.pending if prev else set())):
            with contextlib.suppress(FileNotFoundError, IsADirectoryError):
                (self.root / rel).unlink()
        old_dirs = set(prev.dirs) if prev else set()
        for rel in sorted(old_dirs, key=len, reverse=True):
            with contextlib.suppress(OSError):  # only empty folders go
                (self.root / rel).rmdir()
        self._was_complete = bool(prev and prev.complete) and not doomed
        planned = set(self.planned) | (set(prev.planned) if keep_all and prev else set())
        self.planned = tuple(sorted(planned))
        self.record = Record(
            command=self.command,
            complete=False,
            planned=self.planned,
            files={r: prev.files[r] for r in owned - doomed} if prev else {},
            dirs={d for d in old_dirs if (self.root / d).is_dir()},
            started=time.time(),
        )
        self._before = _walk(self.root, self.planned)
        self._save(complete=False)  # the new manifest first, then the old journal goes
        (self.root / JOURNAL).unlink(missing_ok=True)
        with _OPEN_LOCK:
            _OPEN.append(self)
        return self

    def _journal(self, event: dict) -> None:
        """Append one event to the journal (a write the kernel keeps even if the process is
        killed right after; a line cut short is skipped when read)."""
        with _OPEN_LOCK:
            if self._journal_fh is None:
                self._journal_fh = open(self.root / JOURNAL, "a", encoding="utf-8")  # noqa: SIM115
            self._journal_fh.write(json.dumps(event) + "\n")
            self._journal_fh.flush()

    def rel(self, path: Path) -> str:
        """``path`` relative to the folder (it must lie inside)."""
        return Path(os.path.abspath(path)).relative_to(Path(os.path.abspath(self.root))).as_posix()

    def make_dirs(self, folder: Path) -> None:
        """Create ``folder`` (inside the output folder) and its missing parents, recording
        each as ehakit's before it is created."""
        made = []
        while not folder.exists():
            made.append(folder)
            folder = folder.parent
        for d in reversed(made):
            rel = self.rel(d)
            self._journal({"op": "dir", "path": rel})
            self.record.dirs.add(rel)
            d.mkdir()

    def path(self, rel: str) -> Path:
        """``root / rel`` with its parent folders created (and recorded as ehakit's)."""
        target = self.root / rel
        self.make_dirs(target.parent)
        return target

    def note_pending(self, tmp: Path) -> None:
        """Record a temporary file before it is created (a kill then leaves it on record)."""
        self._journal({"op": "pending", "path": self.rel(tmp)})

    def note_file(self, final: Path, written: Path | None = None) -> None:
        """Record ``final`` as ehakit's with the identity of ``written`` (the temporary that
        is about to be renamed onto it; default ``final`` itself, for a file appended to
        in place)."""
        rel = self.rel(final)
        ident = _identity(written or final)
        event = {"op": "file", "path": rel, "id": ident}
        if written is not None:
            event["tmp"] = self.rel(written)
        self._journal(event)
        self.record.files[rel] = ident
        self._wrote = True

    def close(self, complete: bool) -> None:
        """Consolidate the journal into the manifest, marking the run complete or
        interrupted. A run that failed before writing anything leaves an earlier complete
        run complete (and no trace in a folder it created)."""
        with _OPEN_LOCK:
            if self in _OPEN:
                _OPEN.remove(self)
            if self._journal_fh is not None:
                self._journal_fh.close()
                self._journal_fh = None
        stray = _walk(self.root, self.planned) - self._before - set(self.record.files)
        if stray:
            warnings.warn(
                f"{self.command}: {', '.join(sorted(stray)[:3])} appeared in {self.root} "
                "without being recorded (written without ehakit.outdir.atomic_path); it "
                "counts as the user's",
                UnrecordedFileWarning,
                stacklevel=3,
            )
        if not complete and not self._wrote:
            if self._created and not self.record.files and not _entries(self.root):
                (self.root / MANIFEST).unlink(missing_ok=True)
                (self.root / JOURNAL).unlink(missing_ok=True)
                with contextlib.suppress(OSError):
                    (self.root / LOCK_FILE).unlink(missing_ok=True)
                    self.root.rmdir()
                return
            complete = self._was_complete
        self._save(complete=complete)
        (self.root / JOURNAL).unlink(missing_ok=True)

    def _save(self, complete: bool) -> None:
        rec = self.record
        live = {r: i for r, i in rec.files.items() if (self.root / r).exists()}
        data = {
            "format": FORMAT,
            "command": self.command,
            "complete": complete,
            "started": rec.started or time.time(),
            "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "planned": sorted(self.planned),
            "files": dict(sorted(live.items())),
            "dirs": sorted(d for d in rec.dirs if (self.root / d).is_dir()),
            "note": "Files written by ehakit ([size, mtime_ns] as written); --force deletes "
            "only these, and only if unchanged. Keep this file.",
        }
        path = self.root / MANIFEST
        tmp = path.with_name(f".{MANIFEST}{TMP_MARK}{os.getpid()}")
        tmp.write_text(json.dumps(data, indent=1) + "\n")
        os.replace(tmp, path)


def _why(prev: Record | None, rel: str) -> str:
    """Why the file ``rel`` is not ehakit's (for a refusal)."""
    if prev is not None and rel in prev.files:
        return "was changed after ehakit wrote it"
    return "was not written by ehakit"


def _under(rel: str, top: str) -> bool:
    return rel == top or rel.startswith(top.rstrip("/") + "/")


def _folder_for(path: Path) -> OutputFolder | None:
    """The open output folder that ``path`` lies in (the innermost), if any."""
    target = Path(os.path.abspath(path))
    with _OPEN_LOCK:
        best = None
        for f in _OPEN:
            root = Path(os.path.abspath(f.root))
            if (root in target.parents) and (best is None or len(root.parts) > len(best[0].parts)):
                best = (root, f)
    return best[1] if best else None


# ----------------------------------------------------------------------------- writers
@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Write ``path`` through a temporary sibling (same suffix, so writers that read the
    format from the name work): yields the temporary's path; when the block ends normally
    the file is recorded by the open output folder it lies in (if any) and renamed into
    place, so it appears whole or not at all. Missing parent folders are created (and
    recorded). On an exception the temporary is removed."""
    path = Path(path)
    folder = _folder_for(path)
    tmp = path.with_name(f".{path.stem}{TMP_MARK}{os.getpid()}-{threading.get_ident()}"
                         f"{path.suffix}")  # fmt: skip
    if folder is not None:
        rel = folder.rel(path)
        if path.exists() and not folder.record.owns(folder.root, rel):
            raise OutputFolderError(f"{path} {_why(folder.record, rel)}; not replacing it")
        folder.make_dirs(path.parent)
        folder.note_pending(tmp)
    else:
        path.parent.mkdir(parents=True, exist_ok=True)
    try:
        yield tmp
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    if folder is not None:
        folder.note_file(path, tmp)
    os.replace(tmp, path)


def ensure_dir(folder: str | Path) -> Path:
    """Create ``folder`` and its missing parents; inside an open output folder each one is
    recorded as ehakit's before it is created."""
    folder = Path(folder)
    open_ = _folder_for(folder / "x")
    if open_ is not None:
        open_.make_dirs(folder)
    else:
        folder.mkdir(parents=True, exist_ok=True)
    return folder


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (and record it, see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (see :func:`atomic_path`)."""
    return write_bytes(path, text.encode("utf-8"))


@contextlib.contextmanager
def appending(path: str | Path) -> Iterator[Path]:
    """Append to ``path`` in place (an evaluation log): the open output folder records the
    append before it starts and the file's new identity after it, so a kill in between
    leaves it ehakit's. A file ehakit did not write is refused, never appended to."""
    path = Path(path)
    folder = _folder_for(path)
    if folder is not None:
        rel = folder.rel(path)
        if path.exists() and not folder.record.owns(folder.root, rel):
            raise OutputFolderError(f"{path} {_why(folder.record, rel)}; not appending to it")
        folder.make_dirs(path.parent)
        if not path.exists():  # a new file: on record before it exists
            folder._journal({"op": "file", "path": rel, "id": None})
        folder._journal({"op": "append", "path": rel})
    yield path
    if folder is not None:
        folder.note_file(path)


def adopt(path: str | Path) -> None:
    """Record ``path`` (written in place, e.g. renamed by ehakit) with its identity, if it
    lies in an open output folder."""
    folder = _folder_for(Path(path))
    if folder is not None:
        folder.note_file(Path(path))


# ----------------------------------------------------------------------------- front doors
def check_output_file(
    path: str | Path, option: str, *, force: bool, first_line: str, what: str
) -> None:
    """The single-file form of the rule (``simulate --csv``, ``excite --out``): a new file in
    an existing, writable folder of yours; an existing one only with ``force`` and only if
    ehakit wrote it, recognised by its first line starting with ``first_line`` (``what``
    names it in the refusal)."""
    path = Path(path)
    if path.is_dir():
        raise OutputFolderError(f"{option} {path} is a folder; give a file name")
    if not path.parent.is_dir():
        raise OutputFolderError(f"{option} {path}: folder {path.parent} does not exist")
    check_location(path, option, is_file=True)
    if not path.exists():
        return
    if not force:
        raise OutputFolderError(f"{option} {path} exists; use --force to replace it")
    with open(path, "rb") as fh:
        first = fh.readline(4096).decode("utf-8", "replace")
    if not first.startswith(first_line):
        raise OutputFolderError(
            f"{option} {path} exists and is not {what}; refusing to replace it, even with --force"
        )


def check_output(
    root: str | Path,
    command: str,
    *,
    force: bool = False,
    resume: bool = False,
    accumulate: bool = False,
    planned: Iterable[str] = (),
    option: str = "--out",
    can_resume: bool = False,
    replace_interrupted: bool = True,
) -> None:
    """Raise :class:`OutputFolderError` now if ``command`` could not write ``root`` later.

    Call it before any work. ``can_resume``: the command has ``--resume``.
    """
    folder = OutputFolder(
        Path(root), command, tuple(planned), option, can_resume, replace_interrupted
    )
    folder.check(force=force, resume=resume, accumulate=accumulate)


@contextlib.contextmanager
def output_folder(
    root: str | Path,
    command: str,
    *,
    force: bool = False,
    resume: bool = False,
    accumulate: bool = False,
    planned: Iterable[str] = (),
    replace: Iterable[str] | None = None,
    option: str = "--out",
    can_resume: bool = False,
    replace_interrupted: bool = True,
) -> Iterator[OutputFolder]:
    """Open ``root`` for ``command`` under the folder rule; files written inside the block
    through :func:`atomic_path` (or noted with :func:`adopt`) are recorded as they appear.

    The manifest is marked complete only if the block ends normally; after an exception or
    Ctrl-C the folder counts as interrupted (see the module docstring for what follows).
    """
    folder = OutputFolder(Path(root), command, tuple(planned), option, can_resume,
                          replace_interrupted)  # fmt: skip
    folder.open(force=force, resume=resume, accumulate=accumulate, replace=replace)
    try:
        yield folder
    except BaseException:
        folder.close(complete=False)
        raise
    folder.close(complete=True)


__all__ = [
    "JOURNAL",
    "LOCK_FILE",
    "MANIFEST",
    "OutputFolder",
    "OutputFolderError",
    "Record",
    "UnrecordedFileWarning",
    "adopt",
    "appending",
    "atomic_path",
    "check_location",
    "check_output",
    "check_output_file",
    "ensure_dir",
    "output_folder",
    "read_record",
    "write_bytes",
    "write_text",
]
