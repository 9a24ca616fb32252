"""``run_loop``: the rig runtime's loop in its short form, logging to memory.

``run_loop`` is :func:`ehakit.runtime.runner.run` with a supervisor that arms on the first
reading and enforces only the pump limit, logging to memory. A dry run against
:class:`SimulatedHardware` (no-op clock and sleep) reproduces :func:`ehakit.simulate`
bit for bit. For a rig, use ``ehakit run`` (docs/protocol.md).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ehakit.control.base import Controller
from ehakit.reference import Sine
from ehakit.runtime.hardware import Hardware, SimulatedHardware
from ehakit.runtime.log import ChunkLog, MemoryChunks
from ehakit.runtime.pacing import Pacer
from ehakit.runtime.runner import RunSettings, run
from ehakit.runtime.supervisor import Limits


@dataclass
class LoopLog:
    """What a real-time run recorded, one row per executed sample."""

    time: np.ndarray
    reference: np.ndarray
    angle: np.ndarray
    command: np.ndarray
    skipped: np.ndarray

    @property
    def missed_deadlines(self) -> int:
        """Deadlines skipped because a sample's work finished after them."""
        return int(self.skipped.sum())


def run_loop(
    controller: Controller,
    hardware: Hardware,
    reference: Sine,
    sample_time: float,
    n_samples: int,
    *,
    pump_speed_max: float = np.inf,
    clock: Callable[[], float] = time.perf_counter,
    sleep: Callable[[float], None] = time.sleep,
) -> LoopLog:
    """Run ``controller`` on ``hardware`` for ``n_samples`` periods of ``sample_time`` [s].

    ``clock``/``sleep`` default to the wall clock; pass no-op ones to run as fast as
    possible (a dry run against :class:`SimulatedHardware`). ``pump_speed_max`` [rad/s]
    fills in the controller's ``u_limit`` if it declares none.
    """
    if sample_time <= 0 or n_samples < 1:
        raise ValueError("sample_time must be > 0 s and n_samples >= 1")
    ctrl = controller
    if np.isinf(ctrl.u_limit) and np.isfinite(pump_speed_max):
        ctrl = dataclasses.replace(ctrl, u_limit=pump_speed_max)
    u_max = ctrl.u_limit if math.isfinite(ctrl.u_limit) else math.inf
    settings = RunSettings(
        sample_time=sample_time,
        duration=n_samples * sample_time,
        eval_window=n_samples * sample_time,
        limits=Limits(u_max=u_max, slew=math.inf, link_timeout=math.inf, max_overruns=1 << 30),
        healthy_ticks=1,
        end_on_fault=False,
        connect_timeout=math.inf,
        read_margin=0.0,
    )
    sink = MemoryChunks()
    log = ChunkLog(sink, chunk_rows=max(1, min(n_samples, 10_000)))
    pacer = Pacer(sample_time, clock=clock, sleep=sleep, spin=0.0)
    run(ctrl, hardware, reference, settings, log, pacer=pacer)
    log.flush()
    return LoopLog(
        sink.column("t"), sink.column("ref"), sink.column("y"), sink.column("u"),
        sink.column("skipped"),
    )  # fmt: skip


__all__ = ["Hardware", "LoopLog", "SimulatedHardware", "run_loop"]
