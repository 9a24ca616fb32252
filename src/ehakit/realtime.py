"""Deprecated alias of :mod:`ehakit.runtime.loop` (``run_loop``, ``LoopLog``) and
:mod:`ehakit.runtime.hardware` (``Hardware``, ``SimulatedHardware``).

Importing it warns with a :class:`DeprecationWarning`; import from :mod:`ehakit.runtime`
instead. It will be removed in a future release.
"""

from __future__ import annotations

import warnings

from ehakit.runtime.hardware import Hardware, SimulatedHardware
from ehakit.runtime.loop import LoopLog, run_loop

warnings.warn(
    "ehakit.realtime is deprecated; import run_loop, LoopLog, Hardware and SimulatedHardware "
    "from ehakit.runtime",
    DeprecationWarning,
    stacklevel=2,
)

__all__ = ["Hardware", "LoopLog", "SimulatedHardware", "run_loop"]
