"""The real-time loop: read -> supervise -> controller -> limit -> write -> log, on a grid.

One function, :func:`run`, around the controller's public step
(:meth:`Controller.init` / :meth:`Controller.update`, the per-sample code the simulator
runs). Per tick, in this order:

1. ``hardware.read(until)``: this tick's reading (waiting at most until shortly before
   the next deadline);
2. ``supervisor.observe``: faults latch here, so a fault commands the neutral this tick;
3. operator events (arm / stop / reset from the dashboard), or the automatic arm once
   the link is healthy;
4. if ARMED and a reading arrived: ``controller.update`` with the grid time since the
   last update (skipped ticks included), on the reference at the time since arming;
5. ``supervisor.command``: neutral unless ARMED, else clamped and slew-limited;
6. ``hardware.write`` (its time after the deadline is the tick's ``send_ms``); one log
   row; ``pacer.wait()`` for the next deadline.

The run ends when the armed time reaches ``duration`` (completed), on a fault when no
operator can reset it (faulted), or when ``should_stop()`` turns true (interrupted).
Everything the loop reads about time comes from the pacer's clock, so the whole loop
runs in simulated time on a :class:`~ehakit.runtime.clock.VirtualClock`.
"""

from __future__ import annotations

import contextlib
import math
import queue
from array import array
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ehakit.control.base import Controller
from ehakit.params.spec import ParameterError
from ehakit.reference import Sine, reference_at
from ehakit.runtime.hardware import Hardware
from ehakit.runtime.log import ChunkLog
from ehakit.runtime.pacing import Pacer, summary
from ehakit.runtime.supervisor import ARMED, FAULTED, NEUTRAL, Fault, Limits, Supervisor

COMPLETED, FAULTED_RUN, INTERRUPTED = "completed", "faulted", "interrupted"
INDEX_KEYS = ("Me_deg", "mu_deg", "sigma_deg", "rmse_deg")


@dataclass
class Operator:
    """Commands from outside the loop: ``"arm"``, ``"stop"``, ``"reset"``.

    Thread-safe; the loop takes them at the start of its next tick (:meth:`poll`).
    """

    commands: queue.SimpleQueue = field(default_factory=queue.SimpleQueue)

    def send(self, command: str) -> None:
        """Queue a command; unknown ones are ignored by the loop."""
        self.commands.put(command)

    def poll(self) -> list[str]:
        """The commands sent since the last call, oldest first."""
        out = []
        while not self.commands.empty():
            out.append(self.commands.get_nowait())
        return out


@dataclass
class Outcome:
    """How a run ended: its state, faults, timing figures and tracking indexes.

    ``timing``: ``wake_ms``, ``lateness_ms`` and ``send_ms`` summaries (p50/p99/max),
    ``late_wakes`` and the link's ``late_replies``/``missing_replies``; ``window``: how
    the indexes' evaluation window was covered (see :func:`tracking_metrics`).
    """

    state: str
    faults: list[Fault]
    missed_deadlines: int
    lateness_ms: dict[str, float | None]
    metrics: dict[str, float | None]
    ticks: int
    armed_ticks: int
    link: dict[str, int]
    timing: dict = field(default_factory=dict)
    window: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        """``run.json``'s document (see docs/protocol.md, "Run records")."""
        return {
            "state": self.state,
            "faults": [{"t": f.t, "kind": f.kind, "detail": f.detail} for f in self.faults],
            "missed_deadlines": self.missed_deadlines,
            "lateness_ms": self.lateness_ms,
            "metrics": self.metrics,
            "metrics_window": self.window,
            "timing": self.timing,
        }


@dataclass
class RunSettings:
    """What the loop needs besides the controller and the rig link.

    ``duration`` [s] of armed tracking; ``eval_window`` [s] for the indexes (the trailing
    part of the armed run); ``auto_arm``: arm once ``healthy_ticks`` on-time readings
    came in a row (else an :class:`Operator` arms); ``end_on_fault``: stop the run at the
    first fault (no operator to reset it); ``connect_timeout`` [s] for the first reading.
    """

    sample_time: float
    duration: float
    eval_window: float
    limits: Limits
    auto_arm: bool = True
    healthy_ticks: int = 20
    end_on_fault: bool = True
    connect_timeout: float = 2.0
    read_margin: float = 2.5e-4  # [s] the read gives up this long before the next deadline


class Monitor:
    """What a live display receives. The loop calls :meth:`row` every executed tick with
    the log row (keep it cheap: a few µs at most) and :meth:`status` every
    ``status_every`` ticks and when the run ends."""

    status_every = 50

    def row(self, *row) -> None:
        """One log row, in :data:`ehakit.runtime.log.COLUMNS` order (without p1, p2)."""

    def status(self, info: dict) -> None:
        """The supervisor's state, faults, missed deadlines and link counters."""


def tracking_metrics(
    k: np.ndarray, ref: np.ndarray, y: np.ndarray, armed: np.ndarray, k_end: int, window: int
) -> tuple[dict[str, float | None], dict[str, int]]:
    """Me, mu, sigma, RMSE [deg] of y - ref over the ``window`` grid ticks that end at tick
    ``k_end``, from the executed ticks ``k`` in it that were armed and have a reading.

    Returns the indexes and how the window was covered: ``grid_ticks`` (the window),
    ``skipped`` (deadlines in it the loop missed), ``not_armed``, ``no_reading`` (armed
    ticks without a valid reading) and ``used``. The indexes are None when ``window`` is
    0 (the run did not complete) or fewer than half the window's grid ticks are used.
    """
    from ehakit.metrics import tracking_indexes

    inside = (k > k_end - window) & (k <= k_end)
    ok = inside & armed & np.isfinite(y) & np.isfinite(ref)
    cover = {
        "grid_ticks": int(window),
        "skipped": int(window - inside.sum()),
        "not_armed": int((inside & ~armed).sum()),
        "no_reading": int((inside & armed & ~ok).sum()),
        "used": int(ok.sum()),
    }
    if window < 1 or 2 * cover["used"] < window:
        return dict.fromkeys(INDEX_KEYS), cover
    idx = tracking_indexes(y[ok] - ref[ok])
    return {key: float(idx[key]) for key in INDEX_KEYS}, cover


def refuse_simulator_only(controller: Controller) -> None:
    """Raise if ``controller`` reads the true plant state, which no rig provides."""
    if getattr(controller, "simulator_only", False):
        raise ParameterError(
            f"controller {controller.name!r} is simulator-only: it reads the true plant "
            "state, which a rig does not provide; run it with ehakit.simulate instead"
        )


def run(
    controller: Controller,
    hardware: Hardware,
    reference: Sine,
    settings: RunSettings,
    log: ChunkLog,
    *,
    pacer: Pacer | None = None,
    operator: Operator | None = None,
    monitor: Monitor | None = None,
    should_stop: Callable[[], bool] = lambda: False,
) -> Outcome:
    """Run ``controller`` on ``hardware`` until completed, faulted or stopped.

    ``controller`` must already carry its pump limit (``u_limit``). The log receives one
    row per executed tick (:data:`ehakit.runtime.log.COLUMNS`); flush/close it after.
    ``operator`` is anything with a ``poll() -> list[str]`` (an :class:`Operator`, the
    dashboard).
    """
    refuse_simulator_only(controller)
    ts = settings.sample_time
    pacer = pacer or Pacer(ts)
    clock = pacer.clock
    sup = Supervisor(settings.limits, ts)
    ref_packed = reference.pack()
    n_run = round(settings.duration / ts)
    window = round(settings.eval_window / ts)
    # The last `window` executed ticks cover at least the last `window` grid ticks.
    ring = max(window, 1)
    k_hist = np.full(ring, -1, dtype=np.int64)
    y_hist = np.full(ring, np.nan)
    r_hist = np.full(ring, np.nan)
    a_hist = np.zeros(ring, dtype=bool)
    send = array("d")  # [s] deadline -> command handed to the hardware, per executed tick
    poll = operator.poll if operator is not None else None
    status_every = monitor.status_every if monitor is not None else 0
    pressure = "p1" in log.columns
    update, init = controller.update, controller.init
    state = None
    k_arm = None  # grid tick of the first arm (reference time 0)
    k_update = 0
    armed_ticks = 0
    executed = 0
    y = math.nan
    outcome = INTERRUPTED
    skipped = 0
    # Load the compiled step before the clock starts (the first call loads it from the cache).
    update(init(0.0), 0.0, (0.0, 0.0, 0.0), ts)
    reference_at(ref_packed, 0.0)
    pacer.start()
    sup.expect_link_within(settings.connect_timeout)
    try:
        while True:
            k = pacer.tick
            t = k * ts
            deadline = pacer.deadline(k)
            reading = hardware.read(pacer.deadline(k + 1) - settings.read_margin)
            sup.observe(k, reading, skipped)
            if reading is not None:
                y = reading.angle
            if poll is not None:
                for cmd in poll():
                    if cmd == "arm" and sup.arm():
                        state, k_update = init(y), k
                        k_arm = k if k_arm is None else k_arm
                    elif cmd == "stop":
                        sup.stop()
                    elif cmd == "reset":
                        sup.reset()
            if (
                settings.auto_arm
                and k_arm is None
                and sup.healthy_ticks >= settings.healthy_ticks
                and sup.arm()
            ):
                state, k_update, k_arm = init(y), k, k
            r = math.nan
            u_ctrl = math.nan
            if sup.state == ARMED:
                r, rd, rdd = reference_at(ref_packed, (k - k_arm) * ts)
                if reading is not None:
                    u_ctrl, state = update(state, y, (r, rd, rdd), (k - k_update) * ts or ts)
                    k_update = k
                else:
                    u_ctrl = sup.u_last  # no new reading: hold the last command
            u = sup.command(u_ctrl, y)
            sent = clock() - deadline
            hardware.write(u)
            armed = sup.state == ARMED
            yr = y if reading is not None else math.nan
            i = executed % ring
            k_hist[i], y_hist[i], r_hist[i], a_hist[i] = k, yr, r, armed
            executed += 1
            armed_ticks += armed
            send.append(sent)
            late_ms = pacer.last_lateness * 1e3
            wake_ms = pacer.last_wake * 1e3
            send_ms = sent * 1e3
            if pressure:
                p1, p2 = (reading.p1, reading.p2) if reading is not None else (math.nan, math.nan)
                log.append(
                    k, t, r, yr, u, u_ctrl, sup.state, skipped, late_ms, wake_ms, send_ms, p1, p2
                )
            else:
                log.append(k, t, r, yr, u, u_ctrl, sup.state, skipped, late_ms, wake_ms, send_ms)
            if monitor is not None:
                monitor.row(k, t, r, yr, u, u_ctrl, sup.state, skipped, late_ms, wake_ms, send_ms)
                if k % status_every == 0:
                    monitor.status(_status(sup, pacer, hardware))
            if armed and k_arm is not None and k - k_arm + 1 >= n_run:
                outcome = COMPLETED
                break
            if sup.state == FAULTED and settings.end_on_fault:
                outcome = FAULTED_RUN
                break
            if should_stop():
                break
            skipped = pacer.wait()
    finally:
        with contextlib.suppress(OSError):
            hardware.write(NEUTRAL)
    if sup.faults:
        outcome = FAULTED_RUN
    if monitor is not None:
        info = _status(sup, pacer, hardware)
        info["ended"] = outcome
        monitor.status(info)
    metrics, cover = tracking_metrics(
        k_hist, r_hist, y_hist, a_hist, pacer.tick, window if outcome == COMPLETED else 0
    )
    link = hardware.health()
    timing = {
        "ticks": pacer.tick + 1,
        "executed": executed,
        "late_wakes": pacer.late_wakes,
        "wake_ms": pacer.wake_ms(),
        "send_ms": summary(send, 1e3),
        "late_replies": link.get("late_replies"),
        "missing_replies": link.get("missing_replies"),
    }
    return Outcome(
        state=outcome,
        faults=list(sup.faults),
        missed_deadlines=pacer.missed,
        lateness_ms=pacer.lateness_ms(),
        metrics=metrics,
        ticks=pacer.tick + 1,
        armed_ticks=armed_ticks,
        link=link,
        timing=timing,
        window=cover,
    )


def _status(sup: Supervisor, pacer: Pacer, hardware: Hardware) -> dict:
    return {
        "state": sup.state_name,
        "faults": [{"t": f.t, "kind": f.kind, "detail": f.detail} for f in sup.faults],
        "active": sorted(sup.active),
        "missed_deadlines": pacer.missed,
        "t": pacer.now,
        "link": hardware.health(),
    }
