"""Monte Carlo plant variations: the robustness half of the tuning objective.

A :class:`Variation` scales some truth-rig values and the scenario's load by factors near 1
and carries its own sensor-noise seed. :func:`sample_variations` draws a Latin hypercube of
factors uniform in ``1 ± spread`` for every varied key (default ±20 % on the bulk modulus,
the leakage, both friction coefficients, the actuator inertia and the load mass).

The tuning set and the held-out set come from separate random streams of the same seed
(``numpy.random.default_rng([seed, stream])``) and use disjoint noise-seed ranges, so the
held-out report measures plants and noise that the optimiser never saw.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ehakit.params.rig import Rig
from ehakit.scenario import Scenario

#: The varied keys: rig keys (``plant.NAME``) and the scenario's load.
VARIED = (
    "plant.beta",
    "plant.Ct",
    "plant.Ba",
    "plant.Af",
    "plant.Ja",
    "scenario.load_mass",
)
TUNE_STREAM, HOLDOUT_STREAM = 0, 1
#: Noise seeds of the tuning set are ``SEED_BLOCK * seed + i``, of the held-out set
#: ``SEED_BLOCK * seed + SEED_BLOCK // 2 + i``: disjoint while each set has < 5000 members.
SEED_BLOCK = 10_000


@dataclass(frozen=True)
class Variation:
    """One perturbed plant: ``factors`` multiply the nominal values; ``seed`` seeds noise.

    ``label`` names the variation in reports (``tune-3``, ``holdout-0``, ``nominal``).
    """

    label: str
    factors: tuple[tuple[str, float], ...]
    seed: int

    def rig(self, base: Rig) -> Rig:
        """``base`` with the plant factors applied."""
        over = {}
        for key, f in self.factors:
            if key.startswith("scenario."):
                continue
            section, name = key.split(".", 1)
            over[key] = float(getattr(getattr(base, section), name)) * f
        return base.with_overrides(over) if over else base

    def scenario(self, base: Scenario) -> Scenario:
        """``base`` with the load factor applied (``scenario.NAME`` factors)."""
        over = {
            key.split(".", 1)[1]: float(getattr(base, key.split(".", 1)[1])) * f
            for key, f in self.factors
            if key.startswith("scenario.")
        }
        return base.with_overrides(over) if over else base

    def to_dict(self) -> dict:
        """Plain-data form for reports."""
        return {"label": self.label, "seed": self.seed, "factors": dict(self.factors)}

    @classmethod
    def from_dict(cls, data: dict) -> Variation:
        """Inverse of :meth:`to_dict`."""
        return cls(
            str(data["label"]),
            tuple((str(k), float(v)) for k, v in data["factors"].items()),
            int(data["seed"]),
        )


def nominal(seed: int, label: str = "nominal") -> Variation:
    """The unperturbed rig, with noise seed ``seed``."""
    return Variation(label, tuple((k, 1.0) for k in VARIED), int(seed))


def sample_variations(
    n: int,
    seed: int,
    stream: int = TUNE_STREAM,
    spread: float = 0.2,
    keys: Sequence[str] = VARIED,
    include_nominal: bool = False,
) -> list[Variation]:
    """``n`` variations, factors uniform in ``1 ± spread`` (Latin hypercube).

    Parameters
    ----------
    n : int
        Number of variations (the nominal one counts if ``include_nominal``).
    seed : int
        Seed of the whole set; with ``stream`` it fixes every factor and noise seed.
    stream : int
        :data:`TUNE_STREAM` or :data:`HOLDOUT_STREAM`: separate random streams and noise
        seed ranges.
    spread : float
        Relative half-width of the factors (0.2: ±20 %).
    keys : sequence of str
        Varied keys (``plant.NAME`` or ``scenario.load_mass``).
    include_nominal : bool
        Make the first member the unperturbed rig.
    """
    from scipy.stats import qmc

    if n < 1:
        raise ValueError(f"need at least one variation, got {n}")
    if not 0 <= spread < 1:
        raise ValueError(f"spread must be in [0, 1), got {spread:g}")
    if n >= SEED_BLOCK // 2:
        raise ValueError(f"at most {SEED_BLOCK // 2 - 1} variations per set")
    name = "tune" if stream == TUNE_STREAM else "holdout"
    base_seed = SEED_BLOCK * int(seed) + (0 if stream == TUNE_STREAM else SEED_BLOCK // 2)
    rng = np.random.default_rng([int(seed), int(stream)])
    out: list[Variation] = []
    if include_nominal:
        out.append(nominal(base_seed, f"{name}-0-nominal"))
    m = n - len(out)
    if m > 0:
        u = qmc.LatinHypercube(d=len(keys), seed=rng).random(m)
        factors = 1.0 + spread * (2.0 * u - 1.0)
        for i in range(m):
            j = len(out)
            out.append(
                Variation(
                    f"{name}-{j}",
                    tuple((k, float(f)) for k, f in zip(keys, factors[i], strict=True)),
                    base_seed + j,
                )
            )
    return out


__all__ = [
    "HOLDOUT_STREAM",
    "TUNE_STREAM",
    "VARIED",
    "Variation",
    "nominal",
    "sample_variations",
]
