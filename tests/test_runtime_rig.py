"""ehakit run against ``ehakit rig serve`` (subprocesses on 127.0.0.1 port 0), on the wall clock.

The supervisor's logic, its fault paths, lateness accounting and metrics are tested
exactly on a virtual clock (tests/test_runtime_virtual.py). These tests drive the real
processes, sockets and files, and assert only what holds on a loaded machine: ordering,
no loss, every frame accounted for, faults latched to neutral, the files and exit codes.
The rigs run at the default priority (SCHED_FIFO where allowed, else normal with a
warning); the loops under test mostly at ``--rt-priority 0``, the case of a user without
CAP_SYS_NICE, allowing any number of overruns and a 1 s link silence. A starved machine
may take long to arm a run (20 on-time readings in a row): each run gets a wall-clock
budget and is then interrupted, and the assertions hold for an interrupted run too.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

import ehakit as ek
from ehakit.cli import app
from ehakit.runtime.log import read_log

TS = 1e-3
RIGS = {
    "plain": [],
    "pressure": ["--pressure"],
    "kill": [],
    "noisy": ["--corrupt", "0.05", "--drop", "0.02", "--delay", "0.2"],
}
NORMAL = ["--rt-priority", "0"]
ROBUST = ["--max-overruns", "100000", "--link-timeout-ms", "1000", *NORMAL]
BUDGET = 90.0  # [s] of wall time per run, start-up included, before it is interrupted


def start_rig(*args: str) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "ehakit.cli", "rig", "serve", "--port", "0", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    return proc, 0


def wait_port(proc: subprocess.Popen) -> int:
    line = proc.stdout.readline()
    assert line.startswith("listening on udp://127.0.0.1:"), line + proc.stderr.read()
    return int(line.split(":")[2].split()[0])


@pytest.fixture(scope="module")
def rigs():
    # Compile (or load) the plant step here first, so the rigs started in parallel below
    # all load it from the kernel cache instead of each compiling it.
    from ehakit.runtime.hardware import SimulatedHardware

    SimulatedHardware(ek.load_rig(), 0.1).write(0.0)
    procs = {name: start_rig(*args)[0] for name, args in RIGS.items()}  # start in parallel
    ports = {name: wait_port(p) for name, p in procs.items()}
    yield {name: (procs[name], ports[name]) for name in RIGS}
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs.values():
        p.wait(timeout=10)


def run_cli(out: Path, port: int, *args: str, controller="pid", scenario="fast-light"):
    """``ehakit run`` in this process (for what needs it: monkeypatching, the priority
    it gives back); only for runs that end at once or are short."""
    result = CliRunner().invoke(
        app,
        ["run", "-c", controller, "-s", scenario, "--hardware", f"udp://127.0.0.1:{port}",
         "--out", str(out), *args],
    )  # fmt: skip
    doc = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else None
    return result, doc


def run_proc(out: Path, port: int, *args: str, budget: float = BUDGET):
    """``ehakit run -c pid -s fast-light`` as a process, interrupted (SIGINT, as Ctrl-C)
    if it has not ended within ``budget`` s. Returns (exit status, stdout, run.json)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "ehakit.cli", "run", "-c", "pid", "-s", "fast-light",
         "--hardware", f"udp://127.0.0.1:{port}", "--out", str(out), *args],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        stdout, stderr = proc.communicate(timeout=budget)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    assert "Traceback" not in stderr, stderr
    doc = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else None
    return proc.returncode, stdout + stderr, doc


def link_counts(output: str) -> dict:
    """The ``link: {...}`` line of a run's terminal summary."""
    return json.loads(output.split("link: ", 1)[1].splitlines()[0])


def test_killing_the_rig_mid_run_faults_within_20_ms_plus_one_sample(rigs, tmp_path):
    proc, port = rigs["kill"]
    out = tmp_path / "r"

    def kill_when_running():  # once the run has logged its first chunk (250 ticks)
        end = time.monotonic() + BUDGET
        while time.monotonic() < end and not list((out / "log.parquet").glob("part-*")):
            time.sleep(0.01)
        time.sleep(0.1)
        proc.kill()

    threading.Thread(target=kill_when_running, daemon=True).start()
    code, output, doc = run_proc(out, port, "--duration", "60", "--max-overruns", "100000",
                                 *NORMAL)  # fmt: skip
    assert code == 1, output
    assert doc["state"] == "faulted" and doc["faults"][0]["kind"] == "link_silent"
    log = read_log(tmp_path / "r")
    last = log[log["y"].notna()].iloc[-1]
    fault = log[log["state"] == 2].iloc[0]
    # loop time without a reading, not counting deadlines the loaded loop itself skipped
    skipped = log[(log["k"] > last["k"]) & (log["k"] <= fault["k"])]["skipped"].sum()
    assert fault["t"] - last["t"] - skipped * TS <= 0.020 + TS + 1e-9
    assert fault["u"] == 0.0 and log["t"].iloc[-1] == fault["t"]


def test_pressure_limit_applies_where_pressure_is_measured(rigs, tmp_path):
    # The load holds ~3.3 bar in the lower chamber at rest: a 0.2 MPa limit trips at once.
    code, output, doc = run_proc(tmp_path / "a", rigs["pressure"][1], "--duration", "0.5",
                                 "--pressure-limit", "0.2", *ROBUST)  # fmt: skip
    assert code == 1 and doc["faults"][0]["kind"] == "pressure_limit", output
    log = read_log(tmp_path / "a")
    assert {"p1", "p2"} <= set(log.columns) and (log["u"] == 0.0).all()
    # the same limit is not applied to a rig that measures no pressure
    code, output, doc = run_proc(tmp_path / "b", rigs["plain"][1], "--duration", "0.5",
                                 "--pressure-limit", "0.2", *ROBUST)  # fmt: skip
    assert doc["faults"] == [] and doc["state"] in ("completed", "interrupted"), output
    assert "p1" not in read_log(tmp_path / "b").columns


def test_a_runs_log_accounts_for_every_grid_tick(rigs, tmp_path):
    code, output, doc = run_proc(tmp_path / "r", rigs["plain"][1], "--duration", "2", *ROBUST)
    assert (code, doc["state"]) in ((0, "completed"), (130, "interrupted")), output
    assert doc["faults"] == []
    assert set(doc) == {
        "state", "faults", "missed_deadlines", "lateness_ms", "metrics", "metrics_window",
        "timing",
    }  # fmt: skip
    log = read_log(tmp_path / "r")
    k, skipped = log["k"].to_numpy(), log["skipped"].to_numpy()
    # every grid tick either ran (one row) or was skipped and counted, never both
    assert k[0] == 0 and np.all(np.diff(k) == 1 + skipped[1:])
    assert int(skipped.sum()) == doc["missed_deadlines"] == doc["timing"]["ticks"] - len(log)
    assert (log["lateness_ms"] < 1.0).all()  # no tick ran a period or more late
    assert (log["send_ms"] > 0).all() and log["t"].notna().all() and log["u"].notna().all()
    assert len(log) == doc["timing"]["executed"]
    print(f"load {os.getloadavg()[0]:.1f}: {doc['state']}, {doc['timing']}")  # for the record
    if doc["state"] == "completed":  # the indexes over the ticks of the window that ran
        w = doc["metrics_window"]
        assert w["grid_ticks"] == 2000
        assert w["used"] + w["skipped"] + w["no_reading"] + w["not_armed"] == 2000
        assert (doc["metrics"]["Me_deg"] is None) == (2 * w["used"] < 2000)


def test_corrupted_dropped_and_delayed_replies_are_each_accounted_for(rigs, tmp_path):
    proc, port = rigs["noisy"]
    _, output, doc = run_proc(tmp_path / "r", port, "--duration", "1", *ROBUST)
    assert doc["faults"] == [] and doc["state"] in ("completed", "interrupted"), output
    link = link_counts(output)
    proc.send_signal(signal.SIGINT)  # the rig's own count of what it did
    out, _ = proc.communicate(timeout=30)
    rig = json.loads(out.split("stopped: ", 1)[1])
    framing = sum(link.get(f"rejected_{r}", 0) for r in ("short", "magic", "version", "type",
                                                        "length", "crc"))  # fmt: skip
    assert framing == rig["corrupted"] > 10  # every corrupted reply rejected, and only those
    assert rig["dropped"] > 2 and link["missing_replies"] >= 1
    # every reply the rig sent reached the host and was accepted or rejected by reason;
    # on a loaded machine the rig may answer the last few ticks' requests after the host
    # stopped reading (the replies to the last 50 ms of the run at most)
    rejected = sum(v for key, v in link.items() if key.startswith("rejected_"))
    assert rig["replies"] - 50 <= link["accepted"] + rejected <= rig["replies"]
    assert link["accepted"] <= link["requests"]


def test_sigkill_of_ehakit_run_leaves_a_readable_log(rigs, tmp_path):
    out = tmp_path / "r"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ehakit.cli", "run", "-c", "pid", "-s", "fast-light",
         "--hardware", f"udp://127.0.0.1:{rigs['plain'][1]}", "--out", str(out), *ROBUST],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    deadline = time.monotonic() + BUDGET
    parts = out / "log.parquet"
    while time.monotonic() < deadline and len(list(parts.glob("part-*.parquet"))) < 3:
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    files = sorted(parts.glob("part-*.parquet"))
    assert len(files) >= 3
    for f in files:
        assert pq.read_table(f).num_rows > 0  # each chunk complete
    log = read_log(out)
    assert np.all(np.diff(log["k"].to_numpy()) >= 1)  # no chunk torn or repeated
    assert log["t"].notna().all() and log["u"].notna().all()


def test_out_dir_rules_and_simulator_only_controllers(rigs, tmp_path, monkeypatch):
    port = rigs["plain"][1]
    out = tmp_path / "r"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    result, _ = run_cli(out, port, "--duration", "0.2", *ROBUST)
    assert result.exit_code == 2 and "not empty" in result.output
    # at the default --rt-priority (SCHED_FIFO where allowed, else a warning), in this
    # process: the priority is given back
    result, doc = run_cli(out, port, "--duration", "0.2", "--force", *ROBUST[:4])
    assert (result.exit_code, doc["state"]) == (0, "completed"), (doc, result.output)
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    code, output, doc = run_proc(out, port, "--duration", "0.2", "--force", *ROBUST)
    assert (code, doc["state"]) in ((0, "completed"), (130, "interrupted")), output
    assert (out / "notes.txt").read_text() == "mine"  # --force keeps what ehakit did not write
    names = {p.name for p in out.iterdir()}
    assert names == {"notes.txt", "run.json", "log.parquet", "ehakit-files.json"}, names
    result, _ = run_cli(tmp_path / "x", port, "--hardware", "tcp://nowhere")
    assert result.exit_code == 2 and "udp://HOST:PORT" in result.output

    from ehakit.control.pid import PID

    monkeypatch.setattr(PID, "simulator_only", True, raising=False)
    result, _ = run_cli(tmp_path / "y", port, "--duration", "0.2")
    assert result.exit_code == 2 and "simulator-only" in result.output
    assert not (tmp_path / "y").exists()


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_rig_serve_exits_130_when_interrupted(rigs, sig):
    # Last in the module: it stops the shared rigs. (Every rig of the fixture printed
    # udp://127.0.0.1:PORT: it binds loopback by default.)
    proc = rigs["plain" if sig == signal.SIGINT else "kill"][0]
    if proc.poll() is not None:  # the kill test killed it: start a fresh one
        proc, _ = start_rig()
        wait_port(proc)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert out.splitlines()[-1].startswith("stopped: ") and "Traceback" not in err
    assert "commands" in json.loads(out.split("stopped: ", 1)[1])
