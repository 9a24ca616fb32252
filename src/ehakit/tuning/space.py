"""The search space of ``ehakit tune``: which controller settings are tuned, within what bounds.

Every tuned setting is a :class:`Gain`: a controller override key (``k1``,
``observer.eta``), bounds with their unit and a reason, searched on a logarithmic scale
(gains span decades and must stay positive). The optimiser works in the unit cube
``z in [0, 1]^n``; ``z_i = log(v_i / lo_i) / log(hi_i / lo_i)``, so a CMA-ES step of 0.1 is
a tenth of a gain's log-range whatever its magnitude.

Bounds are a decade either side of the paper's value for ESMOBC (whose gains and units the
paper states) and, for the baselines, whose gain units the paper does not state
(equations.md §6), two decades below and three above: the wider box lets the search find
the right order of magnitude for any reading of ``gain_units`` (a first search with two
decades either side ended with PID's Kp on its upper bound). The DSC filter constants stay
at or above 1 ms, one sample at 1 kHz: their forward-Euler update a_f += (Ts/T)(a - a_f)
is monotone for Ts/T <= 1 and unstable at Ts/T = 2 (a first search ended with T1 on a
2 ms bound).

The ESMO is searched as (ω, L/ω, ε) rather than (ω, η, ε): the boundary-layer error
system is stable only for L = η/ε above about 9ω/8 (:mod:`ehakit.tuning.stability`), a
diagonal constraint in (ω, η, ε) on which half of CMA-ES's candidates would be wasted; in
L/ω it is a plain lower bound. The derived key :data:`L_RATIO` stands for L/ω and is turned
into ``observer.eta`` = (L/ω)·ω·ε by :meth:`SearchSpace.overrides`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ehakit.control.base import Controller
from ehakit.params.search import L_RATIO, Gain, around


def _get(controller: Controller, key: str) -> float:
    if key == L_RATIO:
        o = controller.observer
        return float(o.eta / o.eps / o.omega)
    obj = controller
    for part in key.split("."):
        obj = getattr(obj, part)
    return float(obj)


@dataclass(frozen=True)
class SearchSpace:
    """The tuned settings of one controller and the map from the unit cube to them."""

    controller: str
    gains: tuple[Gain, ...]

    @property
    def keys(self) -> list[str]:
        """Override keys, in coordinate order."""
        return [g.key for g in self.gains]

    @property
    def dim(self) -> int:
        """Number of tuned settings."""
        return len(self.gains)

    def values(self, z: Sequence[float]) -> dict[str, float]:
        """``{key: value}`` of the search coordinates at the unit-cube point ``z``."""
        if len(z) != self.dim:
            raise ValueError(f"expected {self.dim} coordinates, got {len(z)}")
        return {g.key: g.from_unit(zi) for g, zi in zip(self.gains, z, strict=True)}

    def overrides(self, z: Sequence[float]) -> dict[str, float]:
        """Controller overrides at ``z``: :meth:`values` with :data:`L_RATIO` turned into
        ``observer.eta`` (it needs ``observer.omega`` and ``observer.eps`` in the space)."""
        out = self.values(z)
        if L_RATIO in out:
            ratio = out.pop(L_RATIO)
            out["observer.eta"] = ratio * out["observer.omega"] * out["observer.eps"]
        return out

    def to_unit(self, values: Mapping[str, float]) -> np.ndarray:
        """Unit-cube point of ``{key: value}`` (every key of the space needed)."""
        missing = [k for k in self.keys if k not in values]
        if missing:
            raise ValueError(f"missing tuned settings: {', '.join(missing)}")
        return np.array([g.to_unit(values[g.key]) for g in self.gains])

    def of(self, controller: Controller) -> dict[str, float]:
        """The tuned settings' current values in ``controller``."""
        return {k: _get(controller, k) for k in self.keys}

    def build(self, base: Controller, z: Sequence[float]) -> Controller:
        """``base`` with the settings at ``z`` applied."""
        return base.with_overrides(self.overrides(z))

    def to_dict(self) -> dict:
        """Plain-data form for reports."""
        return {"controller": self.controller, "gains": [g.to_dict() for g in self.gains]}


#: ESMO Euler steps per sample of every controller ``ehakit tune`` builds. The ESMO's default
#: is one step per sample (what a rig computes), but tune's observer check is the linear
#: Euler bound at the standstill friction slope (-3840 1/s), which one 1-ms step never meets
#: whatever the gains (observers/esmo.py), so tune keeps the ten steps its results were
#: measured with; gain files record ``substeps`` explicitly.
TUNE_OBSERVER_SUBSTEPS = 10


def paper_controller(name: str) -> Controller:
    """The paper's controller ``name`` as ``ehakit tune`` starts from it (ten ESMO steps,
    if it runs the ESMO)."""
    from ehakit.control import make_controller

    ctrl = make_controller(name)
    if ctrl.observer is not None and ctrl.observer.name == "esmo":
        ctrl = ctrl.with_overrides({"observer.substeps": TUNE_OBSERVER_SUBSTEPS})
    return ctrl


def default_space(name: str) -> SearchSpace:
    """The search space controller ``name`` declares (its class's ``search_space``)."""
    from ehakit.control import controller_class

    cls = controller_class(name)
    declared = getattr(cls, "search_space", None)
    if declared is None:
        raise ValueError(
            f"controller {cls.name!r} declares no search space (a classmethod search_space "
            "returning Gain objects); it cannot be tuned"
        )
    return SearchSpace(cls.name, tuple(declared()))


__all__ = ["L_RATIO", "Gain", "SearchSpace", "around", "default_space"]
