"""The live dashboard of ``ehakit run --dashboard``: a page on 127.0.0.1, served by its
own process.

The page (``static/index.html``, plots by the vendored uPlot 1.6.32 from the npm registry,
MIT licence) shows the reference, angle, error and command scrolling live, the
supervisor state, the timing figures, and arm / stop / reset buttons. Data and commands
go over one websocket (``/ws``): the server pushes ``{"samples": {...}, "status": {...}}``
about 20 times a second; the page sends ``{"cmd": "arm" | "stop" | "reset"}``.

The server (:mod:`ehakit.runtime.dashboard.server`: aiohttp, the websocket pushes, their
JSON, the timing statistics) runs in a separate process at normal priority. The control
loop only writes each log row and, every 50 ticks, its status into a shared-memory
:class:`~ehakit.runtime.dashboard.channel.LiveChannel`, and reads the page's commands
from it once per tick: the page cannot take the loop's GIL or its CPU time. (When it
ran as a thread of the loop's process, opening the page in a browser latched overrun
faults; docs/protocol.md has the measurements.)
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import time

from ehakit.runtime.dashboard.channel import COMMANDS, LiveChannel

__all__ = ["COMMANDS", "Dashboard"]


class Dashboard:
    """The control process's end of the live page: a :class:`~ehakit.runtime.runner.Monitor`
    (:meth:`row`, :meth:`status`) and the loop's operator (:meth:`poll`).

    :meth:`start` creates the channel and starts the server process on ``host:port``
    (port 0: any free one); :meth:`stop` lets it push the final status and ends it.
    """

    status_every = 50

    def __init__(self, host: str = "127.0.0.1", port: int = 8765):
        if host not in ("127.0.0.1", "localhost"):
            raise ValueError("the dashboard binds 127.0.0.1 only (it can arm the rig)")
        self.host = host
        self.port = port
        self.url = ""
        self.channel: LiveChannel | None = None
        self.process: subprocess.Popen | None = None
        self.row = self._no_row
        self.operator = self

    @staticmethod
    def _no_row(*row) -> None:
        return None

    # -- the control loop's side (cheap) ---------------------------------------------------

    def status(self, info: dict) -> None:
        """The supervisor's state, faults and link counters."""
        if self.channel is not None:
            self.channel.set_status(info)

    def poll(self) -> list[str]:
        """Commands from the page since the last tick."""
        return self.channel.poll() if self.channel is not None else []

    # -- the server process ---------------------------------------------------------------

    def start(self, timeout: float = 60.0) -> str:
        """Start the server process; return the page's URL once it serves."""
        self.channel = LiveChannel.create()
        self.row = self.channel.push
        self.process = subprocess.Popen(
            [sys.executable, "-m", "ehakit.runtime.dashboard.server", self.channel.name,
             self.host, str(self.port), str(os.getpid())],
            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True,
            start_new_session=True,  # Ctrl-C in the terminal stops the loop, which stops it
        )  # fmt: skip
        end = time.monotonic() + timeout
        line = ""
        while time.monotonic() < end and self.process.poll() is None:
            if select.select((self.process.stdout,), (), (), 0.2)[0]:
                line = self.process.stdout.readline().strip()
                break
        if not line.startswith("ready "):
            self.stop()
            reason = line.removeprefix("error: ") or f"no answer within {timeout:g} s"
            raise OSError(f"dashboard did not start on {self.host}:{self.port}: {reason}")
        self.url = line.removeprefix("ready ")
        return self.url

    def stop(self, timeout: float = 5.0) -> None:
        """End the server (after its last push of the final status) and free the channel."""
        if self.process is not None:
            if self.channel is not None:
                self.channel.end()
            try:
                self.process.wait(timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
            if self.process.stdout is not None:
                self.process.stdout.close()
            self.process = None
        if self.channel is not None:
            self.row = self._no_row
            self.channel.close()
            self.channel = None
