"""The live dashboard of ``ehakit run --dashboard``: an aiohttp server on 127.0.0.1.

The page (``static/index.html``, plots by the vendored uPlot 1.6.32 from the npm registry,
MIT licence) shows the reference, angle, error and command scrolling live, the
supervisor state, the lateness, and arm / stop / reset buttons. Data and commands go
over one websocket (``/ws``): the server pushes ``{"samples": {...}, "status": {...}}``
about 20 times a second; the page sends ``{"cmd": "arm" | "stop" | "reset"}``.

The server runs in its own thread with its own event loop; the control loop only
appends to a deque (:meth:`Dashboard.sample`) and queues nothing back except through the
:class:`~ehakit.runtime.runner.Operator` it reads once per tick.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import sys
import threading
from importlib import resources

from ehakit.runtime.runner import Monitor, Operator

COMMANDS = ("arm", "stop", "reset")
PUSH_PERIOD = 0.05  # [s]
DECIMATE = 5  # one plotted point per 5 ticks (200 Hz) is smooth at page scale


class Dashboard(Monitor):
    """Serve the page on ``host:port`` (port 0: any free one) in a background thread."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, history: int = 4000):
        if host not in ("127.0.0.1", "localhost"):
            raise ValueError("the dashboard binds 127.0.0.1 only (it can arm the rig)")
        self.host = host
        self.port = port
        self.operator = Operator()
        self._samples: collections.deque = collections.deque(maxlen=history)
        self._status: dict = {"state": "DISARMED"}
        self._n = 0
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._runner = None
        self.url = ""
        self._error: BaseException | None = None

    # -- the control loop's side (cheap) ---------------------------------------------------

    def sample(self, t: float, ref: float, y: float, u: float, state: int) -> None:
        """One tick (decimated to every :data:`DECIMATE`-th)."""
        self._n += 1
        if self._n % DECIMATE == 0:
            self._samples.append((t, ref, y, u, state))

    def status(self, info: dict) -> None:
        """The supervisor's state, faults, lateness and link counters."""
        self._status = info

    # -- the server ---------------------------------------------------------------------

    def start(self, timeout: float = 10.0) -> str:
        """Start serving; return the page's URL."""
        self._thread = threading.Thread(target=self._serve, name="ehakit-dashboard", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout) or self._error is not None:
            raise OSError(f"dashboard did not start on {self.host}:{self.port}: {self._error}")
        return self.url

    def stop(self) -> None:
        """Stop the server (after one last push of the final status)."""
        if self._loop is not None and self._thread is not None:
            fut = asyncio.run_coroutine_threadsafe(self._shutdown(), self._loop)
            with contextlib.suppress(Exception):
                fut.result(timeout=5)
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(timeout=5)

    def _serve(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(self._start_app())
        except BaseException as exc:
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        loop.run_forever()
        loop.close()

    async def _start_app(self) -> None:
        from aiohttp import web

        app = web.Application()
        static = resources.files("ehakit.runtime.dashboard") / "static"
        self._static = static
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._file)
        app.router.add_get("/ws", self._ws)
        app["sockets"] = set()
        self._app = app
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        port = site._server.sockets[0].getsockname()[1]
        self.url = f"http://{self.host}:{port}/"

    async def _shutdown(self) -> None:
        for ws in list(self._app["sockets"]):
            try:
                await self._push(ws)
                await ws.close()
            except Exception:
                pass
        if self._runner is not None:
            await self._runner.cleanup()

    async def _index(self, request):
        from aiohttp import web

        return web.Response(
            text=(self._static / "index.html").read_text(), content_type="text/html"
        )

    async def _file(self, request):
        from aiohttp import web

        name = request.match_info["name"]
        types = {".js": "application/javascript", ".css": "text/css"}
        suffix = name[name.rfind(".") :] if "." in name else ""
        if "/" in name or suffix not in types:
            raise web.HTTPNotFound()
        path = self._static / name
        if not path.is_file():
            raise web.HTTPNotFound()
        return web.Response(body=path.read_bytes(), content_type=types[suffix])

    async def _ws(self, request):
        from aiohttp import WSMsgType, web

        ws = web.WebSocketResponse(heartbeat=5.0)
        await ws.prepare(request)
        request.app["sockets"].add(ws)
        sender = asyncio.ensure_future(self._pusher(ws))
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    cmd = json.loads(msg.data).get("cmd")
                except (ValueError, AttributeError):
                    continue
                if cmd in COMMANDS:
                    self.operator.send(cmd)
        finally:
            sender.cancel()
            request.app["sockets"].discard(ws)
        return ws

    async def _pusher(self, ws) -> None:
        sent = 0  # how many samples this client has had (by running count)
        try:
            while not ws.closed:
                sent = await self._push(ws, sent)
                await asyncio.sleep(PUSH_PERIOD)
        except (ConnectionError, RuntimeError, asyncio.CancelledError):
            return
        except Exception as exc:  # a bug here must not pass silently
            print(f"error: dashboard push failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            await ws.close()

    async def _push(self, ws, sent: int = 0) -> int:
        samples = list(self._samples.copy())  # copy() is atomic under the GIL; iterating is not
        total = self._n // DECIMATE
        new = samples[max(0, len(samples) - (total - sent)) :] if total > sent else []
        cols = list(zip(*new, strict=True)) if new else [[], [], [], [], []]

        def clean(seq):
            return [v if math.isfinite(v) else None for v in seq]

        doc = {
            "samples": {
                "t": list(cols[0]),
                "ref": clean(cols[1]),
                "y": clean(cols[2]),
                "u": clean(cols[3]),
                "state": list(cols[4]),
            },
            "status": self._status,
        }
        await ws.send_str(json.dumps(doc))
        return total
