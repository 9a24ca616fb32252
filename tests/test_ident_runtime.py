"""Identification of a real-time log end to end: ``rig serve --rig FILE``, ``ehakit run``,
``ehakit identify`` (issue 20).

The virtual rig applies each command when it arrives, part-way through a tick; the log's
``send_ms`` says when that was, and the replay applies it there. The run is soft real time
on a shared machine: it allows any number of overruns, and the test is skipped (with the
measured figures) only if the loop missed so many deadlines that the log is refused.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
from statistics import NormalDist

import numpy as np
import pytest
from typer.testing import CliRunner

import ehakit as ek
from ehakit.cli import app
from ehakit.runtime.log import read_log

runner = CliRunner()
BASE = "table1-low-leak"
# The served rig departs from the base as in the issue: Ba +30 %, Ct 3x, Dp -5 %.
SERVED = {"Ba": 13.0, "Ct": 3e-14, "Dp": 0.95 * 0.1544e-7}
FITTED = "Ba,Ct,Dp,motor_time_constant"


def serve(rig_file) -> tuple[subprocess.Popen, int]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "ehakit.cli", "rig", "serve", "--rig", str(rig_file),
         "--pressure", "--port", "0", "--start-angle", "35"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = proc.stdout.readline()
    assert line.startswith("listening on udp://127.0.0.1:"), line + proc.stderr.read()
    return proc, int(line.split(":")[2].split()[0])


def test_a_runtime_log_identifies_the_served_rig(tmp_path):
    rig_file = tmp_path / "served.toml"
    rig_file.write_text(
        f'base = "{BASE}"\n[plant]\n' + "".join(f"{k} = {v!r}\n" for k, v in SERVED.items())
    )
    exp = tmp_path / "exp.toml"
    result = runner.invoke(app, ["excite", "--out", str(exp), "--duration", "20", "--f-min",
                                 "0.1", "--rig", BASE])  # fmt: skip
    assert result.exit_code == 0, result.output
    proc, port = serve(rig_file)
    try:
        result = runner.invoke(app, [
            "run", "-c", "pid", "-s", str(exp), "--hardware", f"udp://127.0.0.1:{port}",
            "--out", str(tmp_path / "run"), "--rig", BASE, "--max-overruns", "100000",
            "--link-timeout-ms", "200",
        ])  # fmt: skip
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    assert doc["state"] == "completed", (doc, result.output)
    frame = read_log(tmp_path / "run")
    armed = frame[frame["state"] == 1]
    missed = int(armed["skipped"].sum()) + int(armed["y"].isna().sum())
    share = missed / max(len(armed), 1)
    if share > 0.02:
        pytest.skip(
            f"the real-time loop missed {missed} of {len(armed)} ticks ({share:.1%}; "
            f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores): more than "
            "identify fills in"
        )
    send = armed["send_ms"].to_numpy()
    assert np.all(send > 0) and np.median(send) < 1.0  # each command sent within its tick
    out = tmp_path / "ident"
    result = runner.invoke(app, ["identify", str(tmp_path / "run" / "log.parquet"), "--out",
                                 str(out), "--params", FITTED, "--base", BASE])  # fmt: skip
    assert result.exit_code == 0, result.output
    found = json.loads((out / "identification.json").read_text())["parameters"]
    # One check of all the served parameters at once: three 95 % intervals all holding in
    # one run fail about 1 run in 7 even when they are exact, so each is widened (in log
    # space, where they are built) to the Bonferroni level of a 99 % family-wise check.
    per_parameter = 1 - 0.01 / len(SERVED)
    widen = NormalDist().inv_cdf(1 - (1 - per_parameter) / 2) / NormalDist().inv_cdf(0.975)
    for name, true in SERVED.items():
        r = found[name]
        assert r["identifiable"], (name, r)
        lo, hi = r["ci95_robust"]
        centre, half = math.sqrt(lo * hi), math.log(hi / lo) / 2 * widen
        assert abs(math.log(true / centre)) <= half, (name, true, r)
    # The rig has an ideal motor: with the delay modelled, no lag is needed to explain it.
    lag = found["motor_time_constant"]
    assert not lag["identifiable"] and lag["value"] == 0.0, lag
    twin = ek.load_rig(out / "identified.toml")
    assert twin.plant.motor_time_constant == 0.0
