"""A virtual clock: simulated time for deterministic runs of the runtime.

The loop (:class:`~ehakit.runtime.pacing.Pacer`), the host side of the link and the
in-process virtual rig (:class:`~ehakit.runtime.virtual_rig.InProcessLink`) all take
their clock as a function, so a test can run the whole runtime on a :class:`VirtualClock`
instead of the wall clock: time then moves only when the code under test sleeps or waits
for a reply, plus a fixed cost per clock read, and the OS's interference is scripted
(:meth:`VirtualClock.stall`). Every figure such a run produces (missed deadlines,
lateness, send times, faults and their times) is exact and the same on an idle laptop
and on a machine at load 10.
"""

from __future__ import annotations

import heapq


class VirtualClock:
    """Simulated time [s], starting at ``start``.

    :meth:`now` is the clock the code under test reads; each read costs ``read_cost``
    seconds (so a spin loop on the clock ends, and a tick's work takes a few µs).
    :meth:`sleep` and :meth:`advance_to` move time forward. :meth:`stall` schedules a
    stretch during which the process cannot run (the OS descheduled it): whatever it was
    doing when the stall began (sleeping, working, spinning) ends no earlier than the
    stall's end. The virtual rig of an in-process link reads :attr:`t` without cost and
    is not affected by the host's stalls (it is another machine).
    """

    def __init__(self, start: float = 0.0, read_cost: float = 1e-6):
        if not read_cost >= 0.0:
            raise ValueError(f"read_cost {read_cost!r}: a time >= 0 s")
        self.t = float(start)
        self.read_cost = read_cost
        self._stalls: list[tuple[float, float]] = []  # (start, end) heap

    def now(self) -> float:
        """The current time [s]; advances it by ``read_cost``."""
        self._advance(self.read_cost)
        return self.t

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` (a stall that begins meanwhile delays the wake-up)."""
        if seconds > 0.0:
            self._advance(seconds)

    def advance_to(self, t: float) -> None:
        """Wait until time ``t`` [s] (e.g. for a reply that arrives then)."""
        if t > self.t:
            self._advance(t - self.t)

    def stall(self, at: float, seconds: float) -> None:
        """From time ``at`` [s] the process cannot run for ``seconds``."""
        if not seconds > 0.0:
            raise ValueError(f"stall of {seconds!r} s: must be > 0")
        heapq.heappush(self._stalls, (at, at + seconds))

    def _advance(self, dt: float) -> None:
        end = self.t + dt
        while self._stalls and self._stalls[0][0] <= end:
            stop = heapq.heappop(self._stalls)[1]
            end = max(end, stop)
        self.t = end
