"""The one output-folder rule of every ehakit command that writes a folder (``--out``).

- ``--out`` that is a file, or that cannot be created (a parent is a file, no permission):
  refused before anything runs.
- A new or empty folder is used as is.
- A folder that holds anything is refused without ``--force`` (or the command's
  ``--resume``), except a folder whose last ehakit run was interrupted: that one is
  replaced without ``--force`` (it holds no finished results).
- ``--force`` replaces only what ehakit wrote there: every command records the files it
  writes in ``OUT/ehakit-files.json`` (the manifest) and ``--force`` deletes exactly the
  files listed there (and the folders ehakit created, once empty). A user's ``notes.txt`` or
  subfolder is never deleted, and a file ehakit would write but did not write itself is
  refused by name, even with ``--force``.

Use it as a context manager around the writing part of a command::

    check_output(out, "analyze", force=force)           # before the long computation
    with output_folder(out, "analyze", force=force, planned=("report.md", "figures")) as folder:
        (folder.root / "report.md").write_text(text)    # anything under OUT is recorded

On leaving the block every file that appeared under ``planned`` (and the manifest's
``complete`` flag) is recorded, also after an exception or Ctrl-C.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from ehakit import jsonio
from ehakit.params.spec import ParameterError

MANIFEST = "ehakit-files.json"
#: A command's lock file (the study's): never counted as content, never deleted.
LOCK_FILE = ".ehakit.lock"
FORMAT = 1


class OutputFolderError(ParameterError):
    """``--out`` cannot be used as asked (a file, not creatable, not empty, foreign file)."""


def _creatable(root: Path, option: str) -> None:
    """Raise unless ``root`` (absent) could be created: its nearest existing parent is a
    writable folder."""
    parent = root.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise OutputFolderError(f"{option} {root}: cannot create it, {parent} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputFolderError(f"{option} {root}: cannot create it, {parent} is not writable")


def _read_manifest(root: Path) -> dict | None:
    path = root / MANIFEST
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        raise OutputFolderError(
            f"{path} is damaged; move it away (ehakit then treats every file in "
            f"{root} as yours)"
        ) from None
    if not isinstance(data, dict) or not isinstance(data.get("files"), list):
        raise OutputFolderError(f"{path} is not an ehakit manifest")
    return data


def _entries(root: Path) -> list[str]:
    if not root.is_dir():
        return []
    return sorted(p.name for p in root.iterdir() if p.name not in (MANIFEST, LOCK_FILE))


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
class OutputFolder:
    """An output folder being written by ``command`` (see the module docstring).

    ``planned`` names the top-level files and folders the command writes; ``owned`` (after
    :meth:`open`) the relative paths of the files ehakit wrote there.
    """

    root: Path
    command: str
    planned: tuple[str, ...] = ()
    option: str = "--out"
    can_resume: bool = False
    owned: set[str] = field(default_factory=set)
    dirs: set[str] = field(default_factory=set)
    _before: set[str] = field(default_factory=set)
    _dirs_before: set[str] = field(default_factory=set)
    _started: float = 0.0
    _was_complete: bool = False
    _created: bool = False

    # ------------------------------------------------------------------ checks
    def check(
        self, *, force: bool = False, resume: bool = False, accumulate: bool = False
    ) -> dict | None:
        """Raise :class:`OutputFolderError` if this run may not write here; change nothing.

        ``resume``: continue the run in the folder (the command checks it is the same
        run). ``accumulate``: the folder collects several runs of the same command (e.g.
        one tuning per controller). Returns the previous manifest, if any.
        """
        root, opt = self.root, self.option
        if root.exists() and not root.is_dir():
            raise OutputFolderError(f"{opt} {root} exists and is not a folder")
        if not root.exists():
            _creatable(root, opt)
            return None
        if not os.access(root, os.W_OK | os.X_OK):
            raise OutputFolderError(f"{opt} {root} is not writable")
        manifest = _read_manifest(root)
        content = _entries(root)
        if not content:
            return manifest
        same = manifest is not None and manifest.get("command") == self.command
        interrupted = same and not manifest.get("complete", False)
        if manifest is not None and not same and (resume or accumulate):
            raise OutputFolderError(
                f"{opt} {root} holds the output of `ehakit {manifest.get('command')}`, not of "
                f"`ehakit {self.command}`"
            )
        if not (force or interrupted or resume or (same and accumulate)):
            shown = ", ".join(content[:4]) + (", ..." if len(content) > 4 else "")
            hint = "--resume to continue a run there, " if self.can_resume else ""
            raise OutputFolderError(
                f"{opt} {root} is not empty ({shown}); use {hint}--force to replace the files "
                "ehakit wrote there (other files are kept), or choose a new folder"
            )
        if resume:
            return manifest  # the command checks that the run there is this one
        owned = self._previous_owned(manifest)
        for name in self.planned:
            if not (root / name).exists():
                continue
            foreign = sorted(_walk(root, [name]) - owned)
            if foreign:
                raise OutputFolderError(
                    f"{opt} {root}: {root / foreign[0]} was not written by ehakit; move it "
                    "away (even --force replaces only files ehakit wrote)"
                )
        return manifest

    def _previous_owned(self, manifest: dict | None) -> set[str]:
        """Files the previous run wrote. For an interrupted run, also the files under its
        planned entries newer than its start (it may have died before recording them)."""
        if manifest is None:
            return set()
        owned = {str(f) for f in manifest.get("files", [])}
        if not manifest.get("complete", False):
            started = float(manifest.get("started", 0.0))
            for rel in _walk(self.root, manifest.get("planned", [])):
                with contextlib.suppress(OSError):
                    if (self.root / rel).stat().st_mtime >= started - 1.0:
                        owned.add(rel)
        return owned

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
        manifest = self.check(force=force, resume=resume, accumulate=accumulate)
        previous = self._previous_owned(manifest)
        interrupted = manifest is not None and not manifest.get("complete", False)
        self._created = not self.root.exists()
        self.root.mkdir(parents=True, exist_ok=True)
        keep_all = (resume or accumulate) and manifest is not None
        if replace is not None:
            doomed = {r for r in previous if any(_under(r, x) for x in replace)}
        elif keep_all:
            doomed = set()
        elif force or interrupted:
            doomed = previous
        else:
            doomed = set()
        for rel in sorted(doomed):
            with contextlib.suppress(FileNotFoundError):
                (self.root / rel).unlink()
        self._was_complete = bool(manifest and manifest.get("complete")) and not doomed
        old_dirs = set(manifest.get("dirs", [])) if manifest else set()
        for rel in sorted(old_dirs, key=len, reverse=True):
            with contextlib.suppress(OSError):  # only empty folders go
                (self.root / rel).rmdir()
        self.owned = previous - doomed
        self.dirs = {d for d in old_dirs if (self.root / d).is_dir()}
        self.planned = tuple(sorted(set(self.planned) | set(manifest.get("planned", [])
                                                            if keep_all and manifest else [])))
        self._before = _walk(self.root, self.planned) - self.owned
        self._dirs_before = {
            str(Path(d).relative_to(self.root))
            for name in self.planned
            if (self.root / name).is_dir()
            for d, _, _ in os.walk(self.root / name)
        } - self.dirs
        self._started = time.time()
        self._save(complete=False)
        return self

    def path(self, rel: str) -> Path:
        """``root / rel`` with its parent folders created (and recorded as ehakit's)."""
        target = self.root / rel
        parent = target.parent
        made = []
        while not parent.exists():
            made.append(parent)
            parent = parent.parent
        for d in reversed(made):
            d.mkdir()
            self.dirs.add(str(d.relative_to(self.root)))
        return target

    def record(self) -> None:
        """Record every file that appeared under the planned entries since :meth:`open`."""
        new = _walk(self.root, self.planned) - self._before
        self.owned |= new
        for rel in new:
            parent = Path(rel).parent
            while str(parent) not in ("", ".") and str(parent) not in self._dirs_before:
                self.dirs.add(str(parent))
                parent = parent.parent

    def close(self, complete: bool) -> None:
        """Record the written files and mark the folder complete (or interrupted).

        A run that failed before changing anything leaves an earlier complete run complete.
        """
        before = set(self.owned)
        self.record()
        if not complete and self.owned == before:
            if self._created and not self.owned and not _entries(self.root):
                # Failed before writing anything into a folder it made: leave no trace.
                (self.root / MANIFEST).unlink(missing_ok=True)
                with contextlib.suppress(OSError):
                    (self.root / LOCK_FILE).unlink(missing_ok=True)
                    self.root.rmdir()
                return
            complete = self._was_complete
        self._save(complete=complete)

    def _save(self, complete: bool) -> None:
        data = {
            "format": FORMAT,
            "command": self.command,
            "complete": complete,
            "started": self._started or time.time(),
            "written": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "planned": sorted(self.planned),
            "files": sorted(self.owned),
            "dirs": sorted(self.dirs),
            "note": "Files written by ehakit; --force deletes only these. Keep this file.",
        }
        path = self.root / MANIFEST
        tmp = path.with_name(f".{MANIFEST}.{os.getpid()}.tmp")
        tmp.write_text(jsonio.dumps(data, indent=1))
        os.replace(tmp, path)


def _under(rel: str, top: str) -> bool:
    return rel == top or rel.startswith(top.rstrip("/") + "/")


def check_output_file(path: str | Path, option: str, *, force: bool, first_line: str,
                      what: str) -> None:
    """The single-file form of the rule (``simulate --csv``, ``excite --out``): a new file in
    an existing, writable folder; an existing one only with ``force`` and only if ehakit
    wrote it, recognised by its first line starting with ``first_line`` (``what`` names it
    in the refusal)."""
    path = Path(path)
    if path.is_dir():
        raise OutputFolderError(f"{option} {path} is a folder; give a file name")
    if not path.parent.is_dir():
        raise OutputFolderError(f"{option} {path}: folder {path.parent} does not exist")
    if not os.access(path.parent, os.W_OK):
        raise OutputFolderError(f"{option} {path}: folder {path.parent} is not writable")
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
) -> None:
    """Raise :class:`OutputFolderError` now if ``command`` could not write ``root`` later.

    ``can_resume``: the command has ``--resume`` (the refusal then mentions it).
    """
    OutputFolder(Path(root), command, tuple(planned), option, can_resume).check(
        force=force, resume=resume, accumulate=accumulate
    )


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
) -> Iterator[OutputFolder]:
    """Open ``root`` for ``command`` under the folder rule; record what the block wrote.

    The manifest is marked complete only if the block ends normally; after an exception or
    Ctrl-C the folder counts as interrupted and the next run replaces it without --force.
    """
    folder = OutputFolder(Path(root), command, tuple(planned), option, can_resume)
    folder.open(force=force, resume=resume, accumulate=accumulate, replace=replace)
    try:
        yield folder
    except BaseException:
        folder.close(complete=False)
        raise
    folder.close(complete=True)


__all__ = [
    "LOCK_FILE",
    "MANIFEST",
    "OutputFolder",
    "OutputFolderError",
    "check_output",
    "check_output_file",
    "output_folder",
]
