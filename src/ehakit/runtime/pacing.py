"""Absolute-deadline pacing: sleep, then spin; late ticks are skipped and counted.

Soft real time on a general-purpose OS: the loop wakes on a fixed grid t0 + k·T, but
nothing guarantees it is scheduled in time. A tick whose work ends after the next
deadline does not make the loop run late ticks to catch up (that would replay stale
commands): the deadlines it missed are skipped and counted, and the loop waits for the
next grid point (as ros2_control's controller manager does).
"""

from __future__ import annotations

import contextlib
import gc
import math
import os
import sys
import time
from array import array
from collections.abc import Callable

import numpy as np


class Pacer:
    """Wakes the caller on the grid ``t0 + k·period`` [s] of ``clock``.

    ``spin`` [s] is the last part of each wait done by polling the clock instead of
    sleeping (the OS wakes a sleeper late by up to a few hundred µs); 0 trusts ``sleep``
    alone (a no-op sleep then runs the loop as fast as it goes: a dry run). ``clock`` and
    ``sleep`` are injectable so tests can drive the pacer with a fake clock.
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
        self._lateness = array("d")  # [s] per executed tick, 8 bytes each
        self.last_lateness = 0.0  # [s] of the current tick

    def start(self) -> float:
        """Start the grid now; tick 0 is due at once. Returns t0 [s]."""
        self.t0 = self.clock()
        self.tick = 0
        return self.t0

    def deadline(self, k: int) -> float:
        """Due time of grid tick ``k`` [s, clock]."""
        return self.t0 + k * self.period

    def wait(self) -> int:
        """Block until the next due grid tick; return how many deadlines were skipped.

        Call after the work of the current tick. If that work ended after the next
        deadline, the deadlines that already passed are skipped (counted in
        :attr:`missed`) and the wait is for the first grid point still ahead.
        """
        now = self.clock()
        nxt = self.tick + 1
        due = self.deadline(nxt)
        skipped = 0
        if now >= due:
            skipped = math.floor((now - due) / self.period) + 1
            nxt += skipped
            due = self.deadline(nxt)
            self.missed += skipped
            self.consecutive_missed += skipped
        else:
            self.consecutive_missed = 0
        rest = due - now - self.spin
        if rest > 0:
            self.sleep(rest)
        clock = self.clock
        now = clock()
        if self.spin > 0.0:
            while now < due:
                now = clock()
        self.last_lateness = now - due if now > due else 0.0
        self._lateness.append(self.last_lateness)
        self.tick = nxt
        return skipped

    @property
    def now(self) -> float:
        """Grid time of the current tick since the start [s]."""
        return self.tick * self.period

    def lateness_ms(self, last: int | None = None) -> dict[str, float | None]:
        """Wake-up lateness after each deadline: p50, p99 and max [ms] (None before a tick),
        over the whole run or the ``last`` ticks."""
        if len(self._lateness) == 0:
            return {"p50": None, "p99": None, "max": None}
        src = self._lateness if last is None else self._lateness[-last:]
        late = np.array(src, dtype=np.float64) * 1e3  # a copy: the array keeps growing
        return {
            "p50": float(np.percentile(late, 50)),
            "p99": float(np.percentile(late, 99)),
            "max": float(late.max()),
        }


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
