"""Absolute-deadline pacing: sleep, then spin; late ticks are skipped and counted.

Soft real time on a general-purpose OS: the loop wakes on a fixed grid t0 + k·T, but
nothing guarantees it is scheduled in time. One rule covers both ways of being late: a
tick never starts a period or more after its deadline. If the work of a tick ends after
the next deadline, or the OS wakes the loop a period or more after it, the deadlines
that passed are skipped and counted (never replayed: that would act on stale readings
and references) and the loop waits for the next grid point ahead (as ros2_control's
controller manager does). So every executed tick starts less than one period after its
own deadline, and its reference is that tick's.

Per executed tick the pacer records how late the OS woke it from its sleep (*before*
the spin, which hides it) and how late the tick started after its deadline (*after* the
spin). :func:`summary` turns either into p50/p99/max.
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import sys
import time
from array import array
from collections.abc import Callable, Sequence

import numpy as np


def summary(values: Sequence[float], scale: float = 1.0) -> dict[str, float | None]:
    """p50, p99 and max of ``values`` times ``scale``, NaN entries ignored (all None if
    there are none)."""
    v = np.array(values, dtype=np.float64) * scale  # a copy: the source may keep growing
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {
        "p50": float(np.percentile(v, 50)),
        "p99": float(np.percentile(v, 99)),
        "max": float(v.max()),
    }


class Pacer:
    """Wakes the caller on the grid ``t0 + k·period`` [s] of ``clock``.

    ``spin`` [s] is the last part of each wait done by polling the clock instead of
    sleeping (the OS wakes a sleeper late by up to a few hundred µs); 0 trusts ``sleep``
    alone (a no-op sleep then runs the loop as fast as it goes: a dry run). ``clock`` and
    ``sleep`` are injectable so tests can drive the pacer with a fake or virtual clock
    (:class:`ehakit.runtime.clock.VirtualClock`).
    """

    def __init__(
        self,
        period: float,
        *,
        spin: float = 2e-4,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not period > 0:
            raise ValueError(f"pacing period must be > 0 s, got {period!r}")
        self.period = period
        self.spin = spin
        self.clock = clock
        self.sleep = sleep
        self.t0 = 0.0
        self.tick = 0  # grid index of the current tick
        self.missed = 0  # deadlines skipped so far
        self.consecutive_missed = 0  # skipped since the last tick that was on time
        self.late_wakes = 0  # waits in which the OS woke the loop a period or more late
        self._lateness = array("d")  # [s] per executed tick, 8 bytes each
        self._wake = array("d")  # [s] per executed tick (NaN: it did not sleep)
        self.last_lateness = 0.0  # [s] the current tick started after its deadline
        self.last_wake = math.nan  # [s] the OS woke the current tick late (NaN: no sleep)

    def start(self) -> float:
        """Start the grid now; tick 0 is due at once. Returns t0 [s]."""
        self.t0 = self.clock()
        self.tick = 0
        return self.t0

    def deadline(self, k: int) -> float:
        """Due time of grid tick ``k`` [s, clock]."""
        return self.t0 + k * self.period

    def _ahead(self, now: float) -> int:
        """The first grid index due after ``now``."""
        k = math.floor((now - self.t0) / self.period) + 1
        while self.deadline(k) <= now:
            k += 1
        return k

    def wait(self) -> int:
        """Block until the next due grid tick; return how many deadlines were skipped.

        Call after the work of the current tick. Deadlines that pass before the loop can
        start them (the work ended after them, or the OS woke the loop a period or more
        after them) are skipped and counted in :attr:`missed`; the wait is then for the
        first grid point still ahead. The executed tick's :attr:`last_lateness` is thus
        always less than one period.
        """
        clock, period, spin = self.clock, self.period, self.spin
        nxt = self.tick + 1
        skipped = 0
        wake = math.nan
        now = clock()
        if now >= self.deadline(nxt):  # the work overran the next deadline
            ahead = self._ahead(now)
            skipped, nxt = ahead - nxt, ahead
        while True:
            due = self.deadline(nxt)
            rest = due - now - spin
            if rest > 0:
                self.sleep(rest)
                now = clock()
                late = now - (due - spin)  # the OS's wake-up lateness, before the spin
                wake = late if math.isnan(wake) else max(wake, late)  # the worst sleep
            if spin > 0.0:
                while now < due:
                    now = clock()
            if now < due + period:
                break
            self.late_wakes += 1  # woke a period or more late: those deadlines are missed
            ahead = self._ahead(now)
            skipped, nxt = skipped + ahead - nxt, ahead
        if skipped:
            self.missed += skipped
            self.consecutive_missed += skipped
        else:
            self.consecutive_missed = 0
        self.last_lateness = now - due if now > due else 0.0
        self.last_wake = wake
        self._lateness.append(self.last_lateness)
        self._wake.append(wake)
        self.tick = nxt
        return skipped

    @property
    def now(self) -> float:
        """Grid time of the current tick since the start [s]."""
        return self.tick * self.period

    def lateness_ms(self, last: int | None = None) -> dict[str, float | None]:
        """How late each tick started after its deadline (after the spin): p50, p99 and
        max [ms] (None before a tick), over the whole run or the ``last`` ticks."""
        return summary(self._lateness if last is None else self._lateness[-last:], 1e3)

    def wake_ms(self, last: int | None = None) -> dict[str, float | None]:
        """How late the OS woke the loop from its sleeps (before the spin: what the spin
        hides while it is shorter than the spin): p50, p99 and max [ms] over the ticks
        that slept."""
        return summary(self._wake if last is None else self._wake[-last:], 1e3)


@contextlib.contextmanager
def realtime(priority: int):
    """Run the block with SCHED_FIFO at ``priority`` (1..99) for the calling thread (threads
    it starts inherit it), the garbage collector's view of the objects alive now frozen (a
    full collection then skips the loaded libraries) and the GIL handed over within 0.1 ms
    (default 5 ms). Yields None, or a warning if the OS refused SCHED_FIFO (it needs root
    or CAP_SYS_NICE; other OSes keep normal priority). ``priority`` 0: no SCHED_FIFO.
    Everything is restored after the block.

    Measured on the loaded 2-core VM (5000 ticks at 1 kHz, sleep then spin): 813 missed
    deadlines and max lateness 8.1 ms without, 12 and 4.6 ms with SCHED_FIFO 50.
    """
    if not 0 <= priority <= 99:
        raise ValueError(f"--rt-priority {priority}: allowed 0 (off) or 1..99")
    gc.collect()
    gc.freeze()
    interval = sys.getswitchinterval()
    sys.setswitchinterval(1e-4)
    warning = None
    changed = False
    if priority > 0:
        if not hasattr(os, "sched_setscheduler"):
            warning = "real-time scheduling is not available on this OS; normal priority"
        else:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
                changed = True
            except OSError as exc:
                warning = (
                    f"SCHED_FIFO {priority} refused ({exc.strerror or exc}); running at "
                    "normal priority: expect more missed deadlines (grant CAP_SYS_NICE, or "
                    "pass --rt-priority 0 to silence this)"
                )
    try:
        yield warning
    finally:
        if changed:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        sys.setswitchinterval(interval)
        gc.unfreeze()
