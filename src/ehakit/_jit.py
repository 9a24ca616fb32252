"""The one place ehakit imports numba: compiled kernels are cached on disk."""

from __future__ import annotations

import dataclasses

import numba
import numpy as np


def njit(func):
    """Compile ``func`` in nopython mode with an on-disk cache (first run pays once)."""
    return numba.njit(cache=True, fastmath=False, error_model="numpy")(func)


def index_of(cls: type) -> dict[str, int]:
    """Position of each dataclass field in its packed float64 vector."""
    return {f.name: i for i, f in enumerate(dataclasses.fields(cls))}


def pack(obj) -> np.ndarray:
    """Pack a parameter dataclass into a float64 vector in field order (numeric fields)."""
    return np.array(
        [float(getattr(obj, f.name)) for f in dataclasses.fields(obj) if "lo" in f.metadata],
        dtype=np.float64,
    )
