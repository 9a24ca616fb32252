"""The rig runtime: the simulator's controller step on a real-time loop, against hardware.

Modules, one concept each: :mod:`~ehakit.runtime.pacing` (absolute deadlines),
:mod:`~ehakit.runtime.protocol` (the UDP frame format), :mod:`~ehakit.runtime.supervisor`
(the safety state machine), :mod:`~ehakit.runtime.hardware` (adapters: UDP, simulated,
the DAQ template), :mod:`~ehakit.runtime.virtual_rig` (``ehakit rig serve``),
:mod:`~ehakit.runtime.log` (the crash-safe Parquet log), :mod:`~ehakit.runtime.runner`
(the loop), :mod:`~ehakit.runtime.dashboard` (the live page) and
:mod:`~ehakit.runtime.cli` (``ehakit rig serve`` and ``ehakit run``).
Soft real time only: see docs/protocol.md for the measured lateness.

:func:`run_loop` (:mod:`~ehakit.runtime.loop`) is the loop's short form: armed at once, the
pump limit only, logged to memory; a dry run against :class:`SimulatedHardware` reproduces
:func:`ehakit.simulate` bit for bit.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ehakit._lazy import lazy_exports

if TYPE_CHECKING:
    from ehakit.runtime.hardware import DaqRig as DaqRig
    from ehakit.runtime.hardware import Hardware as Hardware
    from ehakit.runtime.hardware import SimulatedHardware as SimulatedHardware
    from ehakit.runtime.hardware import UdpHardware as UdpHardware
    from ehakit.runtime.loop import LoopLog as LoopLog
    from ehakit.runtime.loop import run_loop as run_loop
    from ehakit.runtime.runner import RunSettings as RunSettings
    from ehakit.runtime.runner import run as run
    from ehakit.runtime.supervisor import Limits as Limits
    from ehakit.runtime.supervisor import Reading as Reading

if not TYPE_CHECKING:  # type checkers see the imports above, not a fallback
    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__)
