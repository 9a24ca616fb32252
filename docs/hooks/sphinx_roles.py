"""Griffe extension: the docstrings' reStructuredText roles as Markdown code.

ehakit's docstrings cross-reference with Sphinx roles (``:func:`ehakit.simulate```,
``:class:`~ehakit.result.RunResult```), which the source and ``help()`` read well; the
API reference renders Markdown, where a role would show literally. This turns each role
into inline code of its target (``~`` keeps the last name, as Sphinx shows it).
"""

from __future__ import annotations

import re

import griffe

ROLE = re.compile(r":(?:py:)?(?:func|class|meth|mod|data|attr|exc|obj|const):`(~?)([^`]+)`")


def _code(match: re.Match) -> str:
    tilde, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if tilde else target}`"


class SphinxRoles(griffe.Extension):
    """Rewrite the roles of every docstring griffe loads."""

    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = ROLE.sub(_code, obj.docstring.value)
