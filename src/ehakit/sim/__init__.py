"""The sampled-data simulation engine."""

from ehakit.sim.run import SimulationError, simulate

__all__ = ["SimulationError", "simulate"]
