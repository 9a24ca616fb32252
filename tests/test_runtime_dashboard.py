"""The live page in a real headless browser: it loads, its plots update, stop is neutral."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ehakit.runtime.log import read_log

pytestmark = pytest.mark.browser

ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def _line(proc, prefix, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if line.startswith(prefix):
            return line[len(prefix) :].strip()
        if not line and proc.poll() is not None:
            break
    raise AssertionError(f"no {prefix!r} line; stderr: {proc.stderr.read()}")


def _children(pid: int, marker: str) -> list[int]:
    """Child processes of ``pid`` whose command line contains ``marker`` (Linux /proc)."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid and marker in cmdline:
            found.append(int(entry.name))
    return found


def test_page_loads_plots_update_and_stop_puts_the_runtime_in_neutral(chromium_path, tmp_path):
    from playwright.sync_api import sync_playwright

    rig = subprocess.Popen(
        [sys.executable, "-m", "ehakit.cli", "rig", "serve", "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    run = None
    try:
        port = _line(rig, "listening on udp://127.0.0.1:").split()[0]
        out = tmp_path / "run"
        run = subprocess.Popen(
            [sys.executable, "-m", "ehakit.cli", "run", "-c", "pid", "-s", "fast-light",
             "--hardware", f"udp://127.0.0.1:{port}", "--out", str(out), "--dashboard",
             "--dashboard-port", "0", "--duration", "60", "--max-overruns", "100000",
             "--link-timeout-ms", "1000"],  # launching chromium may stall a loaded machine
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        url = _line(run, "dashboard: ")
        assert url.startswith("http://127.0.0.1:")
        server = _children(run.pid, "ehakit.runtime.dashboard.server")
        assert len(server) == 1  # the page is served by its own process, not the loop's
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=chromium_path, headless=True, args=ARGS)
            page = browser.new_page()
            page.goto(url)
            page.set_default_timeout(120_000)  # a loaded machine starts chromium slowly
            page.wait_for_function(
                "document.getElementById('conn').textContent === 'live'", polling=100
            )
            assert page.locator("canvas").count() >= 3  # three uPlot charts drawn
            state = page.text_content("#state")
            assert state == "DISARMED", page.text_content("#faults")  # the page arms
            page.click("#arm")
            page.wait_for_function(
                "document.getElementById('state').textContent === 'ARMED'", polling=100
            )
            n0 = int(page.text_content("#samples"))
            page.wait_for_function(
                f"parseInt(document.getElementById('samples').textContent) > {n0 + 100}",
                polling=100,
            )
            drawn = page.evaluate("data.u.filter(v => v !== null && v !== 0).length")
            assert drawn > 10  # the command plot has the controller's output
            page.click("#stop")
            page.wait_for_function(
                "document.getElementById('state').textContent === 'DISARMED'", polling=100
            )
            t_stop = time.monotonic()
            page.wait_for_function(  # samples after the stop reached the page
                f"parseInt(document.getElementById('samples').textContent) > "
                f"{int(page.text_content('#samples')) + 50}",
                polling=100,
            )
            tail = page.evaluate("data.u.slice(-20)")
            assert all(v == 0 for v in tail)  # neutral
            browser.close()
        assert time.monotonic() - t_stop < 30
        run.send_signal(signal.SIGINT)
        _, err = run.communicate(timeout=30)
        assert run.returncode == 130, err
        assert not Path(f"/proc/{server[0]}").exists()  # the page's server ended with the run
        doc = json.loads((out / "run.json").read_text())
        assert doc["state"] == "interrupted" and doc["faults"] == []
        log = read_log(out)
        armed = log.index[log["state"] == 1]
        after = log.loc[armed[-1] + 1 :]
        assert len(armed) > 100 and len(after) > 50
        assert (after["state"] == 0).all() and (after["u"] == 0.0).all()
    finally:
        for proc in (run, rig):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
