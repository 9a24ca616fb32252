"""Figures: a matplotlib figure to a PNG file, the same way for every report."""

from __future__ import annotations

from pathlib import Path

#: Resolution of every report figure [dots per inch].
DPI = 120


def save_png(fig, path: str | Path, dpi: int = DPI) -> Path:
    """Write ``fig`` (a :class:`matplotlib.figure.Figure`) to ``path`` as PNG (another
    suffix, e.g. ``.svg``, chooses that format), tight bounding box, and close it (a
    report makes many figures; open ones hold memory). Returns the path."""
    import matplotlib.pyplot as plt

    p = Path(path)
    fig.savefig(p, dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return p
