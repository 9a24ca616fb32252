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
6. ``hardware.write`` (the time since the tick's deadline is logged as ``send_ms``); one
   log row; ``pacer.wait()`` for the next deadline.

The run ends when the armed time reaches ``duration`` (completed), on a fault when no
operator can reset it (faulted), or when ``should_stop()`` turns true (interrupted).
"""

from __future__ import annotations

import contextlib
import math
import queue
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ehakit.control.base import Controller
from ehakit.params.spec import ParameterError
from ehakit.reference import Sine, reference_at
from ehakit.runtime.hardware import Hardware
from ehakit.runtime.log import ChunkLog
from ehakit.runtime.pacing import Pacer
from ehakit.runtime.supervisor import ARMED, FAULTED, NEUTRAL, Fault, Limits, Supervisor

COMPLETED, FAULTED_RUN, INTERRUPTED = "completed", "faulted", "interrupted"


@dataclass
class Operator:
    """Commands from outside the loop (the dashboard): ``"arm"``, ``"stop"``, ``"reset"``.

    Thread-safe; the loop takes them at the start of its next tick.
    """

    commands: queue.SimpleQueue = field(default_factory=queue.SimpleQueue)

    def send(self, command: str) -> None:
        """Queue a command; unknown ones are ignored by the loop."""
        self.commands.put(command)


@dataclass
class Outcome:
    """How a run ended: its state, faults, pacing figures and tracking indexes."""

    state: str
    faults: list[Fault]
    missed_deadlines: int
    lateness_ms: dict[str, float | None]
    metrics: dict[str, float | None]
    ticks: int
    armed_ticks: int
    link: dict[str, int]

    def to_json(self) -> dict:
        """``run.json``'s document (see docs/protocol.md, "Run records")."""
        return {
            "state": self.state,
            "faults": [{"t": f.t, "kind": f.kind, "detail": f.detail} for f in self.faults],
            "missed_deadlines": self.missed_deadlines,
            "lateness_ms": self.lateness_ms,
            "metrics": self.metrics,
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
    """What a live display receives. The loop calls :meth:`sample` every tick (keep it
    cheap) and :meth:`status` every ``status_every`` ticks."""

    status_every = 50

    def sample(self, t: float, ref: float, y: float, u: float, state: int) -> None: ...

    def status(self, info: dict) -> None: ...


def tracking_metrics(
    ref: np.ndarray, y: np.ndarray, armed: np.ndarray, window: int
) -> dict[str, float | None]:
    """Me, mu, sigma, RMSE [deg] of y - ref over the last ``window`` armed rows, using the
    rows with a reading. All None for an incomplete run (``window`` 0, fewer armed rows
    than the window) or if fewer than half the rows in it have a reading.
    """
    from ehakit.metrics import tracking_indexes

    keys = ("Me_deg", "mu_deg", "sigma_deg", "rmse_deg")
    if window < 1 or int(armed.sum()) < window:
        return dict.fromkeys(keys)
    y, ref = y[armed][-window:], ref[armed][-window:]
    ok = np.isfinite(y) & np.isfinite(ref)
    if 2 * int(ok.sum()) < window:
        return dict.fromkeys(keys)
    idx = tracking_indexes((y - ref)[ok])
    return {k: float(idx[k]) for k in keys}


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
    """
    refuse_simulator_only(controller)
    ts = settings.sample_time
    pacer = pacer or Pacer(ts)
    sup = Supervisor(settings.limits, ts)
    ref_packed = reference.pack()
    n_run = round(settings.duration / ts)
    window = round(settings.eval_window / ts)
    y_hist = np.full(max(window, 1), np.nan)
    r_hist = np.full(max(window, 1), np.nan)
    commands = operator.commands if operator is not None else None
    status_every = monitor.status_every if monitor is not None else 0
    pressure = "p1" in log.columns
    update, init = controller.update, controller.init
    state = None
    k_arm = None  # grid tick of the first arm (reference time 0)
    k_update = 0
    armed_ticks = 0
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
            reading = hardware.read(pacer.deadline(k + 1) - settings.read_margin)
            sup.observe(k, reading, skipped)
            if reading is not None:
                y = reading.angle
            if commands is not None:
                while not commands.empty():
                    cmd = commands.get_nowait()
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
            send_ms = (pacer.clock() - pacer.deadline(k)) * 1e3
            hardware.write(u)
            armed = sup.state == ARMED
            if armed:
                armed_ticks += 1
                i = armed_ticks % len(y_hist)
                y_hist[i] = y if reading is not None else math.nan
                r_hist[i] = r
            yr = y if reading is not None else math.nan
            late_ms = pacer.last_lateness * 1e3
            if pressure:
                p1, p2 = (reading.p1, reading.p2) if reading is not None else (math.nan, math.nan)
                log.append(k, t, r, yr, u, u_ctrl, sup.state, skipped, late_ms, send_ms, p1, p2)
            else:
                log.append(k, t, r, yr, u, u_ctrl, sup.state, skipped, late_ms, send_ms)
            if monitor is not None:
                monitor.sample(t, r, yr, u, sup.state)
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
    order = np.roll(np.arange(len(y_hist)), -((armed_ticks + 1) % len(y_hist)))
    filled = min(armed_ticks, len(y_hist))
    metrics = tracking_metrics(
        r_hist[order][-filled:] if filled else np.zeros(0),
        y_hist[order][-filled:] if filled else np.zeros(0),
        np.ones(filled, bool),
        window if outcome == COMPLETED else 0,
    )
    return Outcome(
        state=outcome,
        faults=list(sup.faults),
        missed_deadlines=pacer.missed,
        lateness_ms=pacer.lateness_ms(),
        metrics=metrics,
        ticks=pacer.tick + 1,
        armed_ticks=armed_ticks,
        link=hardware.health(),
    )


def _status(sup: Supervisor, pacer: Pacer, hardware: Hardware) -> dict:
    return {
        "state": sup.state_name,
        "faults": [{"t": f.t, "kind": f.kind, "detail": f.detail} for f in sup.faults],
        "active": sorted(sup.active),
        "missed_deadlines": pacer.missed,
        "lateness_ms": pacer.lateness_ms(last=5000),
        "t": pacer.now,
        "link": hardware.health(),
    }
