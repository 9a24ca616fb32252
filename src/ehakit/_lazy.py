"""Lazy public namespaces: a package lists its exports once and imports them on first use.

A public package names its exports as ordinary imports under ``if TYPE_CHECKING:``, which
type checkers, IDEs and the API reference's generator (griffe) read as the real thing;
:func:`lazy_exports` reads the same block from the package's source and imports each name
only when it is first used. So ``import ehakit`` and ``ehakit --help`` stay free of
numba, scipy and matplotlib, and the list of exports exists in one place::

    from typing import TYPE_CHECKING

    from ehakit._lazy import lazy_exports

    if TYPE_CHECKING:
        from ehakit.sim.run import SimulationError, simulate

    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__)
"""

from __future__ import annotations

import ast
import importlib
from collections.abc import Callable
from pathlib import Path


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def declared_exports(package: str, source: str | Path) -> dict[str, str]:
    """``{name: absolute module}`` of the ``from M import name`` statements under
    ``if TYPE_CHECKING:`` in the package's ``__init__`` source file ``source``."""
    tree = ast.parse(Path(source).read_text(encoding="utf-8"))
    exports: dict[str, str] = {}
    for node in tree.body:
        if not (isinstance(node, ast.If) and _is_type_checking(node.test)):
            continue
        for stmt in node.body:
            if not isinstance(stmt, ast.ImportFrom):
                raise TypeError(f"{source}: only 'from M import name' under TYPE_CHECKING")
            module = stmt.module or ""
            if stmt.level:  # relative to the package
                base = package.rsplit(".", stmt.level - 1)[0] if stmt.level > 1 else package
                module = f"{base}.{module}" if module else base
            for alias in stmt.names:
                exports[alias.asname or alias.name] = module
    return exports


def lazy_exports(
    package: str, source: str | Path, extra: tuple[str, ...] = ()
) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """``(__getattr__, __dir__, __all__)`` for ``package`` from its ``TYPE_CHECKING`` block
    (see the module docstring); ``extra`` adds names the package defines itself."""
    exports = declared_exports(package, source)
    names = sorted([*exports, *extra])

    def __getattr__(name: str):
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> list[str]:
        return names

    return __getattr__, __dir__, names
