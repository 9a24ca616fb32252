"""A study whose writer is killed (SIGKILL) again and again loses nothing and resumes."""

from __future__ import annotations

import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq

from ehakit.study import execute_study, load_study, read_results
from ehakit.study.runs import chunk_points

SPEC = """\
[montecarlo]
name = "killed"
controllers = ["esmobc"]
scenarios = ["fast-light"]
runs = 300
seed = 3
sampling = "lhs"
chunk_size = 3

[parameters]
"plant.beta" = { dist = "uniform", percent = 20 }
"plant.Ja" = { dist = "uniform", percent = 20 }
"scenario.load_mass" = { dist = "uniform", low = 1.0, high = 21.0 }
"scenario.duration" = 1.0
"scenario.eval_window" = 0.5
"""

KILLS = 4


def _chunk_files(out: Path) -> dict[str, tuple[int, int, int]]:
    """name -> (inode, mtime_ns, size) of every finished chunk file."""
    files = {}
    for p in (out / "chunks").glob("chunk-*.parquet"):
        st = p.stat()
        files[p.name] = (st.st_ino, st.st_mtime_ns, st.st_size)
    return files


def _assert_all_readable(out: Path, study) -> None:
    for p in (out / "chunks").glob("chunk-*.parquet"):
        chunk = int(p.stem.split("-")[1])
        start, stop = chunk_points(study, chunk)
        table = pq.read_table(p)  # the whole file, not only its footer
        assert table.num_rows == stop - start, p.name
        assert table.column("point").to_pylist() == list(range(start, stop))


def test_writer_killed_repeatedly_leaves_readable_chunks_and_resume_recomputes_none(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC)
    study = load_study(spec)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "ehakit.study", "montecarlo", str(spec), "--out", str(out)]
    command += ["--workers", "1", "--no-figures"]
    rng = random.Random(20231)
    seen: dict[str, tuple[int, int, int]] = {}
    kills = 0
    while kills < KILLS:
        flags = ["--resume"] if (out / "manifest.json").exists() else []
        proc = subprocess.Popen(command + flags, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        # Kill at a random moment once this attempt has written at least one new chunk.
        before = len(_chunk_files(out)) if out.exists() else 0
        deadline = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < deadline:
            if out.exists() and len(_chunk_files(out)) > before:
                time.sleep(rng.uniform(0.0, 0.15))
                break
            time.sleep(0.005)
        if proc.poll() is not None:
            break  # finished before we could kill it: the loop below checks it all the same
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills += 1
        now = _chunk_files(out)
        # Every chunk seen before is still there, untouched (never lost, never rewritten).
        assert {k: now[k] for k in seen} == seen
        _assert_all_readable(out, study)
        seen = now
    assert kills == KILLS, f"the study finished after {kills} kills; make it longer"
    assert 0 < len(seen) < study.n_chunks

    final = subprocess.run([*command, "--resume"], capture_output=True, text=True, timeout=300)
    assert final.returncode == 0, final.stderr
    assert f"already done {len(seen)}" in final.stdout
    now = _chunk_files(out)
    assert {k: now[k] for k in seen} == seen
    assert len(now) == study.n_chunks
    _assert_all_readable(out, study)
    assert (out / "summary.json").is_file()

    # The pieced-together table equals an uninterrupted serial run.
    execute_study(study, tmp_path / "serial", workers=1)
    pd.testing.assert_frame_equal(read_results(out), read_results(tmp_path / "serial"))
