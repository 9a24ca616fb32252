"""The output-folder rule under kills: every file is recorded as it is written, so a run
killed at any moment (SIGKILL, no clean-up) leaves nothing of ehakit's unrecorded and the
next run deletes nothing of the user's.

Each case runs a small writer in a child process and kills it with SIGKILL at a chosen
point (inside a file's write, between the record and the rename, after whole files); then
the user adds files; then the next run starts. The folder is hashed before and after.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from core_helpers import tree_hash
from ehakit.outdir import (
    JOURNAL,
    MANIFEST,
    TMP_MARK,
    OutputFolderError,
    check_location,
    check_output,
    output_folder,
    read_record,
    write_text,
)

PLANNED = ("a.txt", "figs", "logs")

WRITER = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    from ehakit import outdir

    out, mode = Path(sys.argv[1]), sys.argv[2]
    real_replace = os.replace

    def replace(src, dst):
        # The kill between the journal's record and the rename (the manifest's own
        # replace is not counted).
        if mode == "before-rename" and Path(dst).name == "1.png":
            os.kill(os.getpid(), signal.SIGKILL)
        return real_replace(src, dst)

    os.replace = replace
    with outdir.output_folder(out, "demo", planned=("a.txt", "figs", "logs")):
        outdir.write_text(out / "a.txt", "a")
        outdir.write_text(out / "figs" / "1.png", "1")
        with outdir.atomic_path(out / "logs" / "big.bin") as tmp:
            tmp.write_bytes(b"x" * 1000)
            if mode == "mid-write":
                os.kill(os.getpid(), signal.SIGKILL)
        outdir.write_text(out / "figs" / "2.png", "2")
        if mode == "after-files":
            os.kill(os.getpid(), signal.SIGKILL)
    """
)


def killed_run(tmp_path: Path, mode: str) -> Path:
    out = tmp_path / "out"
    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    proc = subprocess.run([sys.executable, str(script), str(out), mode], capture_output=True)
    assert proc.returncode == -9, proc.stderr.decode()  # killed, no clean-up ran
    assert (out / JOURNAL).is_file()
    return out


@pytest.mark.parametrize("mode", ["mid-write", "before-rename", "after-files"])
def test_a_killed_run_leaves_no_orphan_and_the_next_run_keeps_the_users_files(tmp_path, mode):
    out = killed_run(tmp_path, mode)
    record = read_record(out)
    assert record is not None and not record.complete
    # Everything of ehakit's on disk is on record: its files, or a temporary it announced.
    on_disk = {r for r, h in tree_hash(out).items() if h != "dir" and r not in (MANIFEST, JOURNAL)}
    assert on_disk <= set(record.files) | record.pending, on_disk
    # The user adds a note and a subfolder next to the interrupted output.
    (out / "notes.txt").write_text("mine")
    (out / "mine").mkdir()
    (out / "mine" / "k.txt").write_text("k")
    users = {k: v for k, v in tree_hash(out).items() if k.startswith(("notes", "mine"))}
    # The next run replaces the interrupted one without --force, and keeps the user's files.
    with output_folder(out, "demo", planned=PLANNED):
        write_text(out / "a.txt", "again")
    after = tree_hash(out)
    assert {k: after[k] for k in users} == users
    assert not [r for r in after if TMP_MARK in r]  # no temporary left behind
    manifest = json.loads((out / MANIFEST).read_text())
    ehakits = {r for r, h in after.items() if h != "dir" and r != MANIFEST} - set(users)
    assert ehakits == set(manifest["files"]) == {"a.txt"}  # nothing orphaned
    assert manifest["complete"] is True and not (out / JOURNAL).exists()


@pytest.mark.parametrize("mode", ["before-rename", "after-files"])
def test_users_files_where_the_killed_run_wrote_are_never_deleted_even_with_force(tmp_path, mode):
    """The issue's case: after an interrupted run the user writes a file the run would
    write (figs/2.png), a file inside a folder it wrote (logs/my.txt), and over a file
    it did write (a.txt). Neither the next run nor --force deletes or overwrites them."""
    out = killed_run(tmp_path, mode)
    for folder in ("figs", "logs"):
        (out / folder).mkdir(exist_ok=True)
    (out / "figs" / "2.png").write_text("the user's figure")
    (out / "logs" / "my.txt").write_text("the user's notes")
    (out / "a.txt").write_text("the user's a")
    before = tree_hash(out)
    for force in (False, True):
        with (
            pytest.raises(OutputFolderError, match=r"(not written by|changed after) ehakit"),
            output_folder(out, "demo", force=force, planned=PLANNED),
        ):
            write_text(out / "a.txt", "would overwrite")
        assert tree_hash(out) == before
    # Once the user has moved them away, --force replaces only ehakit's files.
    for rel in ("figs/2.png", "logs/my.txt", "a.txt"):
        (out / rel).rename(tmp_path / rel.replace("/", "_"))
    with output_folder(out, "demo", force=True, planned=PLANNED):
        write_text(out / "a.txt", "new")
    assert (out / "a.txt").read_text() == "new"
    assert not [r for r in tree_hash(out) if TMP_MARK in r or r.endswith((".png", ".bin"))]


def test_a_finished_file_changed_by_the_user_is_theirs(tmp_path):
    out = tmp_path / "o"
    with output_folder(out, "demo", planned=("r.md",)):
        write_text(out / "r.md", "ehakit's")
    (out / "r.md").write_text("edited by the user")
    with pytest.raises(OutputFolderError, match="changed after ehakit wrote it"):
        check_output(out, "demo", force=True, planned=("r.md",))
    assert (out / "r.md").read_text() == "edited by the user"


def test_a_resumable_command_keeps_an_interrupted_run_until_resume_or_force(tmp_path):
    out = tmp_path / "o"
    with (
        pytest.raises(KeyboardInterrupt),
        output_folder(out, "demo", planned=("chunks",), can_resume=True),
    ):
        write_text(out / "chunks" / "c0", "finished work")
        raise KeyboardInterrupt
    with pytest.raises(OutputFolderError, match="continue it with --resume, or start over"):
        check_output(out, "demo", planned=("chunks",), can_resume=True)
    assert (out / "chunks" / "c0").read_text() == "finished work"
    with output_folder(out, "demo", resume=True, planned=("chunks",), can_resume=True):
        write_text(out / "chunks" / "c1", "more")
    assert sorted(p.name for p in (out / "chunks").iterdir()) == ["c0", "c1"]


def test_resume_needs_a_run_of_the_same_command(tmp_path):
    (tmp_path / "empty").mkdir()
    for where in ("empty", "absent"):
        with pytest.raises(OutputFolderError, match="nothing to resume"):
            check_output(tmp_path / where, "calibrate", resume=True, can_resume=True)
    with pytest.raises(OutputFolderError, match="exclude each other"):
        check_output(tmp_path / "x", "tune", resume=True, force=True)


@pytest.mark.parametrize("where", ["/", "/usr", "/etc/ehakit-out", "/proc/x", "/sys/x/y"])
def test_system_folders_are_refused(where):
    with pytest.raises(OutputFolderError, match=r"root folder|system folder"):
        check_location(where, "--out")
    with pytest.raises(OutputFolderError, match=r"root folder|system folder"):
        check_location(Path(where) / "log.csv", "--csv", is_file=True)


def test_a_folder_that_cannot_be_created_is_refused(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputFolderError, match="is a file"):
        check_location(tmp_path / "f" / "deeper", "--out")


def test_a_legacy_manifest_counts_only_unchanged_listed_files(tmp_path):
    """Format 1 (before identities) listed names only: a listed file not modified since the
    manifest was saved is ehakit's; an unlisted or later-modified one is the user's."""
    out = tmp_path / "o"
    out.mkdir()
    (out / "r.json").write_text("old")
    (out / "late.json").write_text("old")
    (out / MANIFEST).write_text(json.dumps({
        "format": 1, "command": "demo", "complete": True, "planned": ["r.json", "late.json",
        "u.json"], "files": ["r.json", "late.json"], "dirs": [],
    }))  # fmt: skip
    os.utime(out / "late.json", ns=(2**62, 2**62))  # modified after the manifest
    (out / "u.json").write_text("the user's")
    assert read_record(out).owned(out) == {"r.json"}
