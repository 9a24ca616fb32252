"""Helpers shared by the core tests: short scenarios and a direct plant integrator."""

from __future__ import annotations

import numpy as np

import ehakit as ek
from ehakit.plant import N_STATE, pack_plant, rk4_step


def short(name: str, duration: float = 2.0, window: float = 1.0, **overrides) -> ek.Scenario:
    """A shipped scenario cut to ``duration`` seconds (the tests share two cores)."""
    return ek.load_scenario(name).with_overrides(
        {"duration": duration, "eval_window": window, **overrides}
    )


def integrate(
    plant: ek.PlantParams,
    x0: np.ndarray,
    u: float,
    duration: float,
    h: float = 1e-4,
    every: int = 1,
) -> np.ndarray:
    """Integrate the truth plant with ``rk4_step`` at fixed step ``h`` and held command ``u``.

    Returns the trajectory, one row per ``every`` steps, starting with ``x0``. ``h`` = 100 us
    is the engine's default step (1 ms sample, 10 substeps).
    """
    p = pack_plant(plant)
    x = np.array(x0, dtype=float)
    work = [np.empty(N_STATE) for _ in range(5)]
    rows = [x.copy()]
    for i in range(round(duration / h)):
        rk4_step(x, u, p, h, *work)
        if (i + 1) % every == 0:
            rows.append(x.copy())
    return np.array(rows)


def tree_hash(root) -> dict[str, str]:
    """Relative path -> sha256 of every file (and "dir" for every folder) under ``root``: a
    folder hashed before and after a command shows that nothing was lost or changed."""
    import hashlib
    import os
    from pathlib import Path

    out = {}
    for dirpath, dirs, files in os.walk(root):
        for d in dirs:
            out[str(Path(dirpath, d).relative_to(root))] = "dir"
        for f in files:
            p = Path(dirpath, f)
            out[str(p.relative_to(root))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out
