"""State and disturbance observers."""

from ehakit.observers.esmo import ESMO

__all__ = ["ESMO"]
