"""The sampled-data simulation engine: single runs (:func:`simulate`) and batches
(:func:`simulate_batch`) on the one compiled per-sample path."""

from __future__ import annotations

from typing import TYPE_CHECKING

from ehakit._lazy import lazy_exports

if TYPE_CHECKING:
    from ehakit.sim.batch import BatchResult as BatchResult
    from ehakit.sim.batch import RunSpec as RunSpec
    from ehakit.sim.batch import simulate_batch as simulate_batch
    from ehakit.sim.run import SimulationError as SimulationError
    from ehakit.sim.run import simulate as simulate

if not TYPE_CHECKING:  # type checkers see the imports above, not a fallback
    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__)
