"""The live page's server, in its own process: ``python -m ehakit.runtime.dashboard.server
CHANNEL HOST PORT PARENT_PID`` (started by :class:`ehakit.runtime.dashboard.Dashboard`).

An aiohttp app on 127.0.0.1: ``/`` the page, ``/static/...`` its files, ``/ws`` one
websocket per page. It reads the control loop's rows and status from the shared-memory
:class:`~ehakit.runtime.dashboard.channel.LiveChannel` about 20 times a second and
pushes ``{"samples": {...}, "status": {...}}`` to every page: one plotted point per
:data:`DECIMATE` ticks, and the status with the wake-up lateness, tick lateness and send
time (p50/p99/max over the last :data:`RECENT` ticks) computed here, not in the loop.
A page's ``{"cmd": "arm" | "stop" | "reset"}`` goes back through the channel.

It runs at normal priority (niced) whatever the loop's, ignores Ctrl-C (the loop's
process stops it after one last push) and exits by itself if that process dies.
Prints ``ready URL`` (or ``error: ...``) on stdout once, when it can serve.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys


def _normal_priority() -> None:
    """Never compete with the control loop: SCHED_OTHER, niced."""
    if hasattr(os, "sched_setscheduler"):
        with contextlib.suppress(OSError):
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    with contextlib.suppress(OSError):
        os.nice(10)


PUSH_PERIOD = 0.05  # [s]
DECIMATE = 5  # one plotted point per 5 ticks (200 Hz) is smooth at page scale
RECENT = 5000  # ticks in the status' timing figures (5 s at 1 kHz)
HISTORY = 4000  # plotted points kept for a page that connects late (100 s)


class Feed:
    """What every page is sent: decimated points, numbered, and the latest status."""

    def __init__(self, channel):
        import collections

        import numpy as np

        from ehakit.runtime.dashboard.channel import FIELDS

        self.np = np
        self.channel = channel
        self.col = {name: i for i, name in enumerate(FIELDS)}
        self.seen = 0
        self.points: collections.deque = collections.deque(maxlen=HISTORY)
        self.count = 0  # points made so far
        self.recent = np.zeros((0, len(FIELDS)))
        self.status: dict = {"state": "DISARMED"}

    def update(self) -> None:
        """Take the rows and status the loop published since the last call."""
        from ehakit.runtime.pacing import summary

        np, c = self.np, self.col
        self.seen, rows = self.channel.rows_since(self.seen)
        if len(rows):
            first = self.seen - len(rows)
            pick = (np.arange(first, self.seen) % DECIMATE) == 0
            for r in rows[pick]:
                self.points.append((r[c["t"]], r[c["ref"]], r[c["y"]], r[c["u"]], r[c["state"]]))
            self.count += int(pick.sum())
            self.recent = np.concatenate([self.recent, rows])[-RECENT:]
        status = self.channel.status()
        if status is not None:
            for name in ("lateness_ms", "wake_ms", "send_ms"):
                status[name] = summary(self.recent[:, c[name]])
            self.status = status

    def since(self, sent: int) -> list:
        """The points a page that already has ``sent`` of them lacks."""
        new = self.count - sent
        if new <= 0:
            return []
        pts = list(self.points)
        return pts[max(0, len(pts) - new) :]


def _clean(v):
    """JSON for a browser: NaN and inf become null."""
    import math

    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, dict):
        return {k: _clean(x) for k, x in v.items()}
    if isinstance(v, list | tuple):
        return [_clean(x) for x in v]
    return v


def _document(feed: Feed, points: list) -> str:
    import json

    cols = list(zip(*points, strict=True)) if points else [[], [], [], [], []]
    doc = {
        "samples": {
            "t": list(cols[0]),
            "ref": list(cols[1]),
            "y": list(cols[2]),
            "u": list(cols[3]),
            "state": [int(s) for s in cols[4]],
        },
        "status": feed.status,
    }
    return json.dumps(_clean(doc))


def main(argv: list[str]) -> int:
    """Serve until the loop ends the run or its process dies."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _normal_priority()
    name, host, port, parent = argv[0], argv[1], int(argv[2]), int(argv[3])
    import asyncio
    import json
    from importlib import resources

    from aiohttp import WSMsgType, web

    from ehakit.runtime.dashboard.channel import LiveChannel

    channel = LiveChannel.attach(name)
    feed = Feed(channel)
    static = resources.files("ehakit.runtime.dashboard") / "static"
    sockets: set = set()
    sent: dict = {}

    async def index(request):
        return web.Response(text=(static / "index.html").read_text(), content_type="text/html")

    async def file(request):
        name = request.match_info["name"]
        types = {".js": "application/javascript", ".css": "text/css"}
        suffix = name[name.rfind(".") :] if "." in name else ""
        if "/" in name or suffix not in types or not (static / name).is_file():
            raise web.HTTPNotFound()
        return web.Response(body=(static / name).read_bytes(), content_type=types[suffix])

    async def ws_handler(request):
        ws = web.WebSocketResponse(heartbeat=5.0)
        await ws.prepare(request)
        sockets.add(ws)
        sent[ws] = 0
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    cmd = json.loads(msg.data).get("cmd")
                except (ValueError, AttributeError):
                    continue
                if isinstance(cmd, str):
                    channel.send(cmd)
        finally:
            sockets.discard(ws)
            sent.pop(ws, None)
        return ws

    async def push_all() -> None:
        feed.update()
        for ws in list(sockets):
            points = feed.since(sent.get(ws, 0))
            try:
                await ws.send_str(_document(feed, points))
                sent[ws] = feed.count
            except (ConnectionError, RuntimeError):
                sockets.discard(ws)

    async def serve() -> None:
        app = web.Application()
        app.router.add_get("/", index)
        app.router.add_get("/static/{name}", file)
        app.router.add_get("/ws", ws_handler)
        runner = web.AppRunner(app, access_log=None)
        await runner.setup()
        site = web.TCPSite(runner, host, port)
        try:
            await site.start()
        except OSError as exc:
            print(f"error: dashboard cannot bind {host}:{port}: {exc.strerror or exc}",
                  flush=True)  # fmt: skip
            return
        bound = site._server.sockets[0].getsockname()[1]
        print(f"ready http://{host}:{bound}/", flush=True)
        while not channel.ended and os.getppid() == parent:
            await push_all()
            await asyncio.sleep(PUSH_PERIOD)
        await push_all()  # the final status
        for ws in list(sockets):
            with contextlib.suppress(Exception):  # a page that went away meanwhile
                await ws.close()
        await runner.cleanup()

    try:
        asyncio.run(serve())
    finally:
        orphaned = os.getppid() != parent
        channel.close()
        if orphaned:  # the loop's process died without unlinking the block
            from multiprocessing import shared_memory

            with contextlib.suppress(FileNotFoundError):
                shared_memory.SharedMemory(name=name).unlink()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
