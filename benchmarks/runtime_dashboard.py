"""What the live page costs the control loop: ``ehakit run`` with and without the page open
in a real headless Chromium, on the same machine, alternating.

Run with ``python benchmarks/runtime_dashboard.py [--duration 10] [--repeat 3]
[--controller pid] [--main SRC] [--rt-priority 50] [--out FILE]``. Each repeat runs, against one
``ehakit rig serve``:

* **no page**: ``ehakit run`` without ``--dashboard`` (it arms itself);
* **page**: ``ehakit run --dashboard`` with the page opened in Debian's headless
  Chromium (Playwright) the moment it is served; the page's *arm* starts the run and the
  page stays open, plotting, until the run ends;
* with ``--main SRC`` (the ``src`` folder of another checkout, e.g. an export of
  ``main``), both runs once more with that code (``PYTHONPATH=SRC``), for the
  before/after comparison.

Every run allows any number of overruns and a 1 s link timeout so that it completes; the
figures come from its ``log.parquet`` (the whole run, the page's start-up included):
deadlines missed per 10 s of loop time, *overrun episodes* (5 or more
executed ticks in a row after missed deadlines: each would have latched the default
``--max-overruns 5`` fault), the largest tick lateness, and where the log has them (this
code) the wake-up lateness before the spin and the deadline-to-send time. The load
average is printed beside each run; compare runs of one invocation only.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ARGS = [
    "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]  # fmt: skip


def _line(proc: subprocess.Popen, prefix: str, timeout: float = 120.0) -> str:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if line.startswith(prefix):
            return line[len(prefix) :].strip()
        if not line and proc.poll() is not None:
            break
    raise RuntimeError(f"no {prefix!r} line; stderr: {proc.stderr.read()}")


def _env(src: str | None) -> dict:
    env = dict(os.environ)
    if src:
        env["PYTHONPATH"] = src
    return env


def _episodes(skipped: np.ndarray, length: int = 5) -> int:
    """Runs of ``length`` or more consecutive executed ticks that follow missed deadlines."""
    late = np.concatenate([[False], skipped > 0, [False]])
    edges = np.flatnonzero(np.diff(late.astype(np.int8)))
    return int(((edges[1::2] - edges[::2]) >= length).sum())


def figures(out: Path) -> dict:
    """What the log says about the run's timing."""
    parts = sorted((out / "log.parquet").glob("part-*.parquet"))
    log = pd.concat([pd.read_parquet(p) for p in parts]).sort_values("k")
    skipped = log["skipped"].to_numpy()
    doc = json.loads((out / "run.json").read_text())
    row = {
        "state": doc["state"],
        "ticks": int(log["k"].iloc[-1]) + 1,
        "missed": int(skipped.sum()),
        "missed_per_10s": float(skipped.sum()) * 1e4 / (int(log["k"].iloc[-1]) + 1),
        "episodes": _episodes(skipped),
        "late_max_ms": float(log["lateness_ms"].max()),
        "faults": [f["kind"] for f in doc["faults"]],
        "Me_deg": doc["metrics"]["Me_deg"],
    }
    for col in ("wake_ms", "send_ms"):
        if col in log:
            v = log[col].dropna().to_numpy()
            row[f"{col[:4]}_p99_ms"] = float(np.percentile(v, 99))
            row[f"{col[:4]}_max_ms"] = float(v.max())
    return row


def one_run(port: int, args, page: bool, src: str | None, chromium: str | None) -> dict:
    out = Path(tempfile.mkdtemp(prefix="ehakit-dash-")) / "run"
    cmd = [
        sys.executable, "-m", "ehakit.cli", "run", "-c", args.controller, "-s", "fast-light",
        "--hardware", f"udp://127.0.0.1:{port}", "--out", str(out),
        "--duration", str(args.duration), "--max-overruns", "100000",
        "--link-timeout-ms", "1000", "--rt-priority", str(args.rt_priority),
    ]  # fmt: skip
    if page:
        cmd += ["--dashboard", "--dashboard-port", "0"]
    load = os.getloadavg()[0]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=_env(src))  # fmt: skip
    try:
        if page:
            from playwright.sync_api import sync_playwright

            url = _line(proc, "dashboard: ")
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=chromium, headless=True, args=ARGS)
                tab = browser.new_page()
                tab.set_default_timeout(300_000)  # a loaded machine starts chromium slowly
                tab.goto(url)
                tab.wait_for_function(
                    "document.getElementById('conn').textContent === 'live'", polling=100
                )
                # arm (after a reset if something latched a fault before the page came up)
                while not tab.text_content("#state").startswith("ARMED"):
                    if proc.poll() is not None:
                        break
                    if tab.text_content("#state") == "FAULTED":
                        tab.click("#reset")
                    tab.click("#arm")
                    time.sleep(0.5)
                proc.wait(timeout=args.duration * 10 + 120)  # the page plots all along
                browser.close()
        else:
            proc.wait(timeout=args.duration * 10 + 120)
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=30)
    row = {"load": load, **figures(out)}
    shutil.rmtree(out.parent, ignore_errors=True)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=10.0, help="armed seconds per run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--controller", default="pid")
    ap.add_argument("--main", default=None, help="src folder of the code to compare with")
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=50,
        help="of the loop and the rig (0: normal priority, as without root)",
    )
    ap.add_argument("--out", type=Path, default=None, help="write the rows as JSON here")
    args = ap.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        sys.exit("error: chromium not installed (scripts/ensure-chromium.sh)")
    rig = subprocess.Popen(
        [sys.executable, "-m", "ehakit.cli", "rig", "serve", "--port", "0",
         "--rt-priority", str(args.rt_priority)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    port = int(_line(rig, "listening on udp://127.0.0.1:").split()[0])
    modes = [("no page", False, None), ("page", True, None)]
    if args.main:
        modes += [("no page, --main code", False, args.main),
                  ("page, --main code", True, args.main)]  # fmt: skip
    rows = []
    try:
        for i in range(args.repeat):
            for name, page, src in modes:
                row = {"mode": name, "repeat": i, **one_run(port, args, page, src, chromium)}
                rows.append(row)
                print(json.dumps(row), flush=True)
    finally:
        rig.terminate()
        rig.communicate(timeout=30)
    print(f"\n{args.controller}, {args.duration:g} s armed per run, --rt-priority "
          f"{args.rt_priority}; per mode, median over {args.repeat}:")  # fmt: skip
    frame = pd.DataFrame(rows)
    wanted = ("load", "ticks", "missed_per_10s", "episodes", "late_max_ms", "wake_p99_ms",
              "wake_max_ms", "send_p99_ms", "send_max_ms", "Me_deg")  # fmt: skip
    cols = [c for c in wanted if c in frame]
    print(frame.groupby("mode", sort=False)[cols].median().to_string(float_format="%.3g"))
    missed = frame.groupby("mode", sort=False)["missed_per_10s"].median()
    for base, page in (("no page", "page"), ("no page, --main code", "page, --main code")):
        if base in missed and page in missed:
            print(f"missed deadlines per 10 s, {page} / {base}: "
                  f"{missed[page]:.3g} / {missed[base]:.3g}")  # fmt: skip
    if args.out:
        args.out.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
