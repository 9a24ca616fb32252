"""Plain-Python controllers, for prototyping a law before writing its compiled step.

Subclass :class:`PythonController` as a ``@dataclass(frozen=True)`` (settings fields as
for any controller) and write :meth:`~PythonController.init` and
:meth:`~PythonController.update` in plain Python; the state can be any Python object.
``simulate``, ``simulate_batch``, studies and ``reproduce`` accept it; the plant is still
compiled, but every sample makes several calls between Python and compiled code.

Cost (measured, docs/controllers.md): a 40-s fast-light run takes several times the
compiled controller's time, and a batch of them runs one run after another on one thread
(the Python step holds the GIL), so use it to try an idea, then port the law to a step.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

from ehakit.control.base import Controller


@dataclass(frozen=True)
class PythonController(Controller):
    """Base of plain-Python controllers (slow: for prototyping)."""

    python: ClassVar[bool] = True
    observer: Any = None

    def init(self, y0: float) -> Any:  # type: ignore[override]
        """Fresh state for a run whose first measured angle is ``y0`` [rad]."""
        raise NotImplementedError

    def update(self, state: Any, y: float, ref: tuple[float, float, float], ts: float,
               truth=None) -> tuple[float, Any]:  # type: ignore[override]  # fmt: skip
        """One sample: return the pump command [rad/s] and the next state."""
        raise NotImplementedError

    @classmethod
    def compiled_step(cls):
        """A Python controller has no compiled step."""
        from ehakit.control.interface import PluginError

        raise PluginError(f"controller {cls.name!r} is a plain-Python controller")
