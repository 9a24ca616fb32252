"""MkDocs hook: the API reference pages list exactly what each public package's ``__all__``
says, in the order of ``__all__``.

A reference page holds the marker ``<!-- api: PACKAGE -->``; this hook replaces it with one
mkdocstrings block per public name (``::: PACKAGE.NAME``, rendered from the docstrings
by griffe). A name that is the same object as one of ``ehakit.__all__`` gets a short entry
with its own anchor and a link to the one documented at the top level, so every object is
documented once. ``tests/test_docs_site.py`` checks the built pages against ``__all__``.
"""

from __future__ import annotations

import importlib
import re

import ehakit

MARKER = re.compile(r"<!-- api: ([\w.]+) -->")


def _block(package: str, name: str) -> str:
    return f"::: {package}.{name}\n    options:\n      heading_level: 2\n"


def _heading(package: str, name: str) -> str:
    """An entry's heading with the anchor mkdocstrings would give it (raw HTML: Markdown
    would read the underscores of ``__version__`` as emphasis)."""
    return f'<h2 id="{package}.{name}"><code>{package}.{name}</code></h2>\n\n'


def _same_as_top_level(package: str, name: str) -> bool:
    if package == "ehakit" or name not in ehakit.__all__:
        return False
    return getattr(importlib.import_module(package), name) is getattr(ehakit, name)


def reference_markdown(package: str) -> str:
    """The Markdown that documents ``package.__all__``."""
    module = importlib.import_module(package)
    parts = []
    for name in module.__all__:
        if name == "__version__":
            parts.append(
                _heading(package, name)
                + f"The package version, `{ehakit.__version__}` (one place: "
                "`src/ehakit/__init__.py`; `ehakit --version` prints it).\n"
            )
        elif _same_as_top_level(package, name):
            parts.append(
                _heading(package, name)
                + f"The same object as [`ehakit.{name}`](index.md#ehakit.{name}).\n"
            )
        else:
            parts.append(_block(package, name))
    return "\n".join(parts)


def on_page_markdown(markdown: str, page, config, files) -> str:
    return MARKER.sub(lambda m: reference_markdown(m.group(1)), markdown)
