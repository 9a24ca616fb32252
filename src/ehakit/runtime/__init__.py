"""The rig runtime: the simulator's controller step on a real-time loop, against hardware.

Modules, one concept each: :mod:`~ehakit.runtime.pacing` (absolute deadlines),
:mod:`~ehakit.runtime.protocol` (the UDP frame format), :mod:`~ehakit.runtime.supervisor`
(the safety state machine), :mod:`~ehakit.runtime.hardware` (adapters: UDP, simulated,
the DAQ template), :mod:`~ehakit.runtime.virtual_rig` (``ehakit rig serve``),
:mod:`~ehakit.runtime.log` (the crash-safe Parquet log), :mod:`~ehakit.runtime.runner`
(the loop), :mod:`~ehakit.runtime.dashboard` (the live page) and
:mod:`~ehakit.runtime.cli` (``ehakit rig serve`` and ``ehakit run``).
Soft real time only: see docs/protocol.md for the measured lateness.
"""
