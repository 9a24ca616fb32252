"""ehakit run against the virtual rig (``ehakit rig serve`` subprocesses on 127.0.0.1 port 0).

Every fault path of the supervisor is driven here through the rig's fault injection. The
machine running the tests may be loaded, so the runs that test something other than
overruns allow many of them (``--max-overruns``); the overrun test keeps the default 5.
"""

from __future__ import annotations

import json
import math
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
    "drop19": ["--drop-burst", "0.4:19"],
    "drop20": ["--drop-burst", "0.4:20"],
    "stall": ["--stall-at", "0.3"],
    "freeze": ["--freeze-encoder-at", "0.3"],
    "jump": ["--encoder-jump-at", "0.3"],
    "pressure": ["--pressure"],
    "kill": [],
    "limits": [],
    "noisy": ["--corrupt", "0.1", "--drop", "0.02", "--delay", "0.2"],
}
ROBUST = ["--max-overruns", "100000"]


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
    result = CliRunner().invoke(
        app,
        ["run", "-c", controller, "-s", scenario, "--hardware", f"udp://127.0.0.1:{port}",
         "--out", str(out), *args],
    )  # fmt: skip
    doc = json.loads((out / "run.json").read_text()) if (out / "run.json").exists() else None
    return result, doc


def null_runs(y: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of each run of missing readings."""
    missing = np.isnan(y)
    runs, start = [], None
    for i, m in enumerate(missing):
        if m and start is None:
            start = i
        elif not m and start is not None:
            runs.append((start, i - start))
            start = None
    if start is not None:
        runs.append((start, len(y) - start))
    return runs


def test_dropping_19_consecutive_replies_keeps_running(rigs, tmp_path):
    result, doc = run_cli(tmp_path / "r", rigs["drop19"][1], "--duration", "0.8", *ROBUST)
    assert doc["state"] == "completed", (doc, result.output)
    assert result.exit_code == 0
    log = read_log(tmp_path / "r")
    assert max(n for _, n in null_runs(log["y"].to_numpy())) >= 19  # the burst happened


def test_dropping_20_consecutive_replies_faults_in_the_20th_tick(rigs, tmp_path):
    result, doc = run_cli(tmp_path / "r", rigs["drop20"][1], "--duration", "0.8", *ROBUST)
    assert result.exit_code == 1 and doc["state"] == "faulted"
    assert [f["kind"] for f in doc["faults"]] == ["link_silent"]
    log = read_log(tmp_path / "r")
    fault_row = int(np.argmax(log["state"].to_numpy() == 2))
    start, n = null_runs(log["y"].to_numpy())[-1]
    assert start + n - 1 == fault_row and n == 20  # faulted in the tick of the 20th miss
    assert log["u"].iloc[fault_row] == 0.0  # neutral in the same tick
    assert doc["faults"][0]["t"] == pytest.approx(log["t"].iloc[fault_row])


def test_killing_the_rig_mid_run_faults_within_20_ms_plus_one_sample(rigs, tmp_path):
    proc, port = rigs["kill"]
    out = tmp_path / "r"

    def kill_when_running():  # once the run has logged its first chunk (250 ticks)
        end = time.monotonic() + 30
        while time.monotonic() < end and not list((out / "log.parquet").glob("part-*")):
            time.sleep(0.01)
        time.sleep(0.1)
        proc.kill()

    threading.Thread(target=kill_when_running, daemon=True).start()
    result, doc = run_cli(out, port, "--duration", "10", *ROBUST)
    assert result.exit_code == 1
    assert doc["state"] == "faulted" and doc["faults"][0]["kind"] == "link_silent"
    log = read_log(tmp_path / "r")
    last = log[log["y"].notna()].iloc[-1]
    fault = log[log["state"] == 2].iloc[0]
    # loop time without a reading, not counting deadlines the loaded loop itself skipped
    skipped = log[(log["k"] > last["k"]) & (log["k"] <= fault["k"])]["skipped"].sum()
    assert fault["t"] - last["t"] - skipped * TS <= 0.020 + TS + 1e-9
    assert fault["u"] == 0.0 and log["t"].iloc[-1] == fault["t"]


def test_a_stalled_rig_trips_the_overrun_fault(rigs, tmp_path):
    # From 0.3 s the rig answers each read 1.5 ms late: the loop waits for it and overruns.
    _, doc = run_cli(tmp_path / "r", rigs["stall"][1], "--duration", "3")
    assert doc["state"] == "faulted" and doc["faults"][0]["kind"] == "overrun", doc
    # Fault times on the rig count from its first command (the run's first read comes a
    # little before the run's t = 0), so the fault is at most ~0.3 s into the run.
    assert doc["faults"][0]["t"] <= 0.45
    log = read_log(tmp_path / "r")
    assert (log["state"] == 1).sum() > 20  # armed and running before the stall
    # Each of the 5 overrun ticks either waited for a reply that came after its deadline
    # or came after missed deadlines; which of the two depends on the phase at which the
    # stall meets the tick grid (measured on the idle machine: 3-4 late replies in 9 of 10
    # runs, 0 late and 5 skipping ticks in 1), so the test accounts for all five.
    late = int(doc["faults"][0]["detail"].split(" in ")[1].split()[0])
    fault = int(np.argmax(log["state"].to_numpy() == 2))
    skipping = int((log["skipped"].to_numpy()[fault - 4 : fault + 1] > 0).sum())
    assert 0 <= late <= 5 and late + skipping >= 5, (late, skipping, doc["faults"][0])


@pytest.mark.parametrize(
    ("rig", "kind"), [("freeze", "encoder_frozen"), ("jump", "encoder_jump")]
)
def test_encoder_faults(rigs, tmp_path, rig, kind):
    _, doc = run_cli(tmp_path / "r", rigs[rig][1], "--duration", "3", *ROBUST)
    assert doc["state"] == "faulted" and doc["faults"][0]["kind"] == kind, doc
    assert doc["faults"][0]["t"] <= 0.45  # injected 0.3 s after the rig's first command
    log = read_log(tmp_path / "r")
    assert (log["state"] == 1).sum() > 20  # armed and running before the encoder failed
    assert log["u"].iloc[-1] == 0.0


def test_pressure_limit_applies_where_pressure_is_measured(rigs, tmp_path):
    # The load holds ~3.3 bar in the lower chamber at rest: a 0.2 MPa limit trips at once.
    _, doc = run_cli(tmp_path / "a", rigs["pressure"][1], "--duration", "0.5",
                     "--pressure-limit", "0.2", *ROBUST)  # fmt: skip
    assert doc["faults"][0]["kind"] == "pressure_limit"
    assert {"p1", "p2"} <= set(read_log(tmp_path / "a").columns)
    # the same limit is not applied to a rig that measures no pressure
    _, doc = run_cli(tmp_path / "b", rigs["plain"][1], "--duration", "0.5",
                     "--pressure-limit", "0.2", *ROBUST)  # fmt: skip
    assert doc["state"] == "completed"
    assert "p1" not in read_log(tmp_path / "b").columns


def test_soft_angle_limits(rigs, tmp_path):
    port = rigs["limits"][1]  # its own rig: it must start at rest at 5 deg
    # fast-light goes to 45 deg: above 10 deg only inward (negative) commands pass
    _, doc = run_cli(tmp_path / "a", port, "--duration", "2", "--angle-limits", "-20:15", *ROBUST)
    log = read_log(tmp_path / "a")
    inside = log["y"] > math.radians(10.0)
    assert inside.any() and (log.loc[inside, "u"] <= 0.0).all()
    assert (log["u_ctrl"][inside] > 0).any()  # the controller wanted out; it was held back
    # starting outside the limits (the rig now rests below 15 deg) faults before arming
    _, doc = run_cli(tmp_path / "b", port, "--duration", "1", "--angle-limits", "30:60", *ROBUST)
    assert doc["state"] == "faulted" and doc["faults"][0]["kind"] == "angle_limit"
    assert (read_log(tmp_path / "b")["u"] == 0.0).all()


def test_a_non_finite_command_faults_to_neutral(rigs):
    from ehakit.runtime.hardware import UdpHardware
    from ehakit.runtime.log import ChunkLog, MemoryChunks
    from ehakit.runtime.runner import RunSettings, run
    from ehakit.runtime.supervisor import Limits

    class Broken:
        """PID whose output turns NaN after 100 updates."""

        def __init__(self):
            self.inner = ek.make_controller("pid", u_limit=3000.0)
            self.n = 0

        def init(self, y):
            return self.inner.init(y)

        def update(self, state, y, ref, ts):
            self.n += 1
            u, state = self.inner.update(state, y, ref, ts)
            return (math.nan if self.n > 100 else u), state

    hw = UdpHardware(f"udp://127.0.0.1:{rigs['plain'][1]}", TS)
    sink = MemoryChunks()
    lim = Limits(u_max=3000.0, slew=5e5, max_overruns=100000)
    scen = ek.load_scenario("fast-light")
    log = ChunkLog(sink, 100)
    out = run(Broken(), hw, scen.reference, RunSettings(TS, 2.0, 1.0, lim), log)
    log.flush()
    hw.close()
    assert out.state == "faulted" and out.faults[0].kind == "command_invalid"
    u, state = sink.column("u"), sink.column("state")
    assert u[-1] == 0.0 and state[-1] == 2 and np.isfinite(u).all()


def test_a_10_s_run_tracks_within_2x_of_simulate(rigs, tmp_path):
    _check_tracking(rigs, tmp_path, "pid")


@pytest.mark.slow
def test_a_10_s_esmobc_run_tracks_within_2x_of_simulate(rigs, tmp_path):
    _check_tracking(rigs, tmp_path, "esmobc")


def _check_tracking(rigs, tmp_path, name):
    sim = ek.simulate(ek.make_controller(name), "fast-light", "default-rig").metrics()["Me_deg"]
    result, doc = run_cli(tmp_path / "r", rigs["plain"][1], "--duration", "10", *ROBUST,
                          controller=name)  # fmt: skip
    assert doc["state"] == "completed", (doc, result.output)
    me = doc["metrics"]["Me_deg"]
    print(f"{name}: Me rig {me:.3f} deg, simulate {sim:.3f} deg; lateness {doc['lateness_ms']}, "
          f"missed {doc['missed_deadlines']}")  # fmt: skip
    assert me <= 2.0 * sim
    assert set(doc) == {"state", "faults", "missed_deadlines", "lateness_ms", "metrics"}


def test_corrupted_dropped_and_delayed_replies_are_counted_and_survived(rigs, tmp_path):
    result, doc = run_cli(tmp_path / "r", rigs["noisy"][1], "--duration", "1", *ROBUST)
    assert doc["state"] == "completed", (doc, result.output)
    link = json.loads(result.output.split("link: ", 1)[1].splitlines()[0])
    assert link["rejected_crc"] > 10 and link["missing_replies"] > 10
    assert link["accepted"] > 0.7 * link["requests"]


def test_the_rig_holds_a_command_only_for_its_hold_time(rigs):
    import socket

    from ehakit.runtime import protocol as pr

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.settimeout(1.0)
    addr = ("127.0.0.1", rigs["plain"][1])  # --hold-ms 50 (the default)
    time.sleep(0.2)  # let the rig's previous session go idle

    def ask(seq):
        sock.sendto(pr.encode_command(seq, int(time.monotonic() * 1e6), 50.0, pr.REPLY), addr)
        frame = pr.parse(sock.recv(256))
        assert not isinstance(frame, str)
        return frame, seq + 1

    # A loaded machine can deschedule the rig for longer than its hold time between taking
    # a command and replying; a few fresh commands give one reply inside the hold.
    seq = 0
    for _ in range(5):
        frame, seq = ask(seq)
        if not frame.payload[6] & pr.HOLD_EXPIRED:
            break
    assert frame.payload[5] == 50.0 and not frame.payload[6] & pr.HOLD_EXPIRED
    sock.sendto(pr.encode_command(seq, int(time.monotonic() * 1e6), 50.0, 0), addr)
    time.sleep(0.15)  # > --hold-ms without a command
    frame, _ = ask(seq + 1)
    assert frame.payload[6] & pr.HOLD_EXPIRED  # the rig had stopped the pump by itself
    sock.close()


def test_sigkill_of_ehakit_run_leaves_a_readable_log(rigs, tmp_path):
    out = tmp_path / "r"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ehakit.cli", "run", "-c", "pid", "-s", "fast-light",
         "--hardware", f"udp://127.0.0.1:{rigs['plain'][1]}", "--out", str(out), *ROBUST],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    deadline = time.monotonic() + 60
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
    result, doc = run_cli(out, port, "--duration", "0.2", "--force", *ROBUST)
    assert result.exit_code == 0 and doc["state"] == "completed"
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # real-time priority given back
    result, doc = run_cli(out, port, "--duration", "0.2", "--force", *ROBUST)
    assert result.exit_code == 0
    assert (out / "notes.txt").read_text() == "mine"  # --force keeps what ehakit did not write
    result, _ = run_cli(tmp_path / "x", port, "--hardware", "tcp://nowhere")
    assert result.exit_code == 2 and "udp://HOST:PORT" in result.output

    from ehakit.control.pid import PID

    monkeypatch.setattr(PID, "simulator_only", True, raising=False)
    result, _ = run_cli(tmp_path / "y", port, "--duration", "0.2")
    assert result.exit_code == 2 and "simulator-only" in result.output
    assert not (tmp_path / "y").exists()


def test_rig_exits_cleanly_on_sigterm(rigs):
    # Last in the module: it stops the shared rig. (Every rig of the fixture printed
    # udp://127.0.0.1:PORT: it binds loopback by default.)
    proc = rigs["plain"][0]
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert out.startswith("stopped: ") and "Traceback" not in err
    assert json.loads(out.split("stopped: ", 1)[1])["commands"] > 0
