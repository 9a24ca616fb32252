"""What a controller declares about its tuning: the settings ``ehakit tune`` may change.

A controller's ``search_space`` classmethod returns :class:`Gain` objects: an override key
(``k1``, ``observer.eta``), bounds with their unit and a reason. The types live here, below
the controllers, so that a controller declares its space without importing the tuning
tools (which import the controller registry); :mod:`ehakit.tuning.space` builds the search
from them.

Example (the unit cube is what the optimiser searches; a gain is log-scaled in it):

>>> from ehakit.params import Gain, around
>>> k1 = around("k1", 90.0, 1, "1/s", "a decade either side of the paper's value")
>>> k1.lo, k1.hi
(9.0, 900.0)
>>> round(k1.from_unit(0.5), 9), k1.to_unit(900.0)
(90.0, 1.0)
>>> Gain("T1", 1e-3, 0.1, "s", "1 ms to 0.1 s").to_unit(1e-2)
0.5
"""

from __future__ import annotations

import math
from dataclasses import dataclass

L_RATIO = "observer.L/omega"
"""Derived search key: the ESMO's fast gain over its bandwidth, L/ω = η/(ε ω) [-]."""


@dataclass(frozen=True)
class Gain:
    """One tuned setting.

    Attributes
    ----------
    key : str
        Override key for :meth:`Controller.with_overrides`, e.g. ``"k1"`` or
        ``"observer.omega"``.
    lo, hi : float
        Bounds, in ``unit`` (0 < lo < hi).
    unit : str
        Unit of the value.
    reason : str
        Why the bounds are where they are.
    """

    key: str
    lo: float
    hi: float
    unit: str
    reason: str = ""

    def __post_init__(self) -> None:
        if not 0 < self.lo < self.hi:
            raise ValueError(f"{self.key}: need 0 < lo < hi, got [{self.lo:g}, {self.hi:g}]")

    def from_unit(self, z: float) -> float:
        """Value for the unit coordinate ``z`` (clipped to [0, 1])."""
        z = min(max(float(z), 0.0), 1.0)
        return float(self.lo * (self.hi / self.lo) ** z)

    def to_unit(self, value: float) -> float:
        """Unit coordinate of ``value`` (clipped to the bounds)."""
        v = min(max(float(value), self.lo), self.hi)
        return float(math.log(v / self.lo) / math.log(self.hi / self.lo))

    def to_dict(self) -> dict:
        """Plain-data form for reports."""
        return {"key": self.key, "lo": self.lo, "hi": self.hi, "unit": self.unit,
                "reason": self.reason}  # fmt: skip


def around(
    key: str, paper: float, decades: float, unit: str, reason: str, up: float | None = None
) -> Gain:
    """Bounds ``decades`` below and ``up`` (default: as many) decades above ``paper``."""
    return Gain(key, paper / 10.0**decades, paper * 10.0 ** (decades if up is None else up),
                unit, reason)  # fmt: skip


__all__ = ["L_RATIO", "Gain", "around"]
