"""Draws of a study's points, each a pure function of (study, point index).

Streams come from :class:`numpy.random.SeedSequence` with the study's master seed as
entropy and a ``spawn_key`` naming the purpose, so they are independent and any chunk can
be recomputed alone:

- ``random`` sampling: parameter ``key`` of point ``i`` draws from
  ``SeedSequence(seed, spawn_key=(PARAMETER_STREAM, i, crc32(key)))``; adding or removing a
  parameter leaves the other parameters' draws unchanged.
- ``lhs`` sampling: one Latin hypercube over all points (``scipy.stats.qmc``) seeded by
  ``spawn_key=(LHS_STREAM,)``, its columns the random parameters sorted by key; point ``i``
  is row ``i``. The design depends on the number of runs, not on the chunking.
- sensor-noise seed of point ``i``: ``spawn_key=(NOISE_STREAM, i)``, shared by all
  controllers and scenarios of the point (common random numbers: paired comparisons).
"""

from __future__ import annotations

import functools
import zlib

import numpy as np

from ehakit.study.design import SWEEP, Study

PARAMETER_STREAM, LHS_STREAM, NOISE_STREAM = 1, 2, 3


@functools.lru_cache(maxsize=4)
def _lhs_design(seed: int, n: int, d: int) -> np.ndarray:
    """The study's whole Latin hypercube, n x d in [0, 1) (cached per process)."""
    from scipy.stats import qmc  # scipy.stats costs about a second to import

    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(LHS_STREAM,)))
    design = qmc.LatinHypercube(d=d, rng=rng).random(n)
    design.setflags(write=False)
    return design


def unit_draws(study: Study, start: int, stop: int) -> np.ndarray:
    """Draws in [0, 1) of points ``start..stop-1``: one column per random parameter
    (:attr:`Study.random_parameters` order)."""
    params = study.random_parameters
    if not params:
        return np.zeros((stop - start, 0))
    if study.sampling == "lhs":
        return np.array(_lhs_design(study.seed, study.n_points, len(params))[start:stop])
    tags = [zlib.crc32(p.key.text.encode()) for p in params]
    out = np.empty((stop - start, len(params)))
    for row, i in enumerate(range(start, stop)):
        for col, tag in enumerate(tags):
            ss = np.random.SeedSequence(study.seed, spawn_key=(PARAMETER_STREAM, i, tag))
            out[row, col] = np.random.default_rng(ss).random()
    return out


def noise_seeds(study: Study, start: int, stop: int) -> np.ndarray:
    """Sensor-noise seeds (non-negative int64) of points ``start..stop-1``."""
    out = np.empty(stop - start, dtype=np.int64)
    for row, i in enumerate(range(start, stop)):
        ss = np.random.SeedSequence(study.seed, spawn_key=(NOISE_STREAM, i))
        out[row] = int(ss.generate_state(1, dtype=np.uint64)[0] >> np.uint64(1))
    return out


def grid_values(study: Study, start: int, stop: int) -> np.ndarray:
    """Axis values of grid points ``start..stop-1`` (one column per axis; x varies fastest)."""
    if study.kind != SWEEP:
        raise ValueError("grid_values needs a sweep study")
    shape = [len(a.values) for a in study.axes]
    out = np.empty((stop - start, len(shape)))
    for row, i in enumerate(range(start, stop)):
        rest = i
        for col, axis in enumerate(study.axes):
            rest, j = divmod(rest, shape[col])
            out[row, col] = axis.values[j]
    return out


def grid_shape(study: Study) -> tuple[int, ...]:
    """Points along each axis (x first)."""
    return tuple(len(a.values) for a in study.axes)
