"""State and disturbance observers."""

from ehakit.observers.base import NoObserver, Observer
from ehakit.observers.esmo import ESMO

__all__ = ["ESMO", "NoObserver", "Observer"]
