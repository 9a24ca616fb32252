"""Lazy public namespaces: a package lists its exports and imports them on first use.

This keeps ``import ehakit`` and ``ehakit --help`` free of numba, scipy and matplotlib.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable


def lazy_exports(
    package: str, exports: dict[str, str], extra: tuple[str, ...] = ()
) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """``(__getattr__, __dir__, __all__)`` for ``package``.

    ``exports`` maps each public name to the module that defines it, absolute
    (``"ehakit.sim"``) or relative to the package (``"report"``).
    """
    names = sorted([*exports, *extra])

    def __getattr__(name: str):
        if name in exports:
            module = exports[name]
            if not module.startswith("ehakit"):
                module = f"{package}.{module}"
            return getattr(importlib.import_module(module), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return names

    return __getattr__, __dir__, names
