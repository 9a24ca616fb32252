"""Tables: rows of cells rendered to Markdown, HTML or a terminal table; one number format."""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any


def number(value: float | None, spec: str = ".4g", missing: str = "n/a") -> str:
    """A number as a cell: ``format(value, spec)``; ``missing`` for None or NaN, ``inf`` /
    ``-inf`` for an infinite value (a real one, e.g. an infinite gain margin)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return missing
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return format(value, spec)


@dataclass
class Table:
    """A table: a header row and rows of cells (strings, or numbers formatted with
    :func:`number`). ``align`` is one of ``"left"``, ``"right"`` per column (default left);
    ``caption`` is shown above it in HTML and the terminal."""

    columns: Sequence[str]
    rows: list[Sequence[Any]] = field(default_factory=list)
    align: Sequence[str] | None = None
    caption: str = ""

    def __post_init__(self) -> None:
        for row in self.rows:
            self._check(row)
        if self.align is not None and len(self.align) != len(self.columns):
            raise ValueError(f"align has {len(self.align)} entries for {len(self.columns)} columns")

    def _check(self, row: Sequence[Any]) -> None:
        if len(row) != len(self.columns):
            raise ValueError(f"a row has {len(row)} cells for {len(self.columns)} columns: {row!r}")

    def add(self, *cells: Any) -> None:
        """Append one row."""
        self._check(cells)
        self.rows.append(cells)

    def _cells(self, row: Sequence[Any]) -> list[str]:
        return [c if isinstance(c, str) else number(c) for c in row]

    def _aligns(self) -> list[str]:
        return list(self.align) if self.align is not None else ["left"] * len(self.columns)

    def to_markdown(self) -> str:
        """GitHub-flavoured Markdown, one line per row (no trailing newline)."""
        rule = ["---:" if a == "right" else "---" for a in self._aligns()]
        lines = ["| " + " | ".join(self.columns) + " |", "|" + "|".join(rule) + "|"]
        lines += ["| " + " | ".join(self._cells(r)) + " |" for r in self.rows]
        return "\n".join(lines)

    def to_html(self) -> str:
        """An HTML ``<table>`` (cells escaped)."""
        style = [' style="text-align:right"' if a == "right" else "" for a in self._aligns()]
        cols = zip(self.columns, style, strict=True)
        head = "".join(f"<th{s}>{html.escape(c)}</th>" for c, s in cols)
        body = "".join(
            "<tr>"
            + "".join(
                f"<td{s}>{html.escape(c)}</td>" for c, s in zip(self._cells(r), style, strict=True)
            )
            + "</tr>"
            for r in self.rows
        )
        caption = f"<caption>{html.escape(self.caption)}</caption>" if self.caption else ""
        return f"<table>{caption}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"

    def to_rich(self):
        """A :class:`rich.table.Table` for the terminal."""
        from rich.table import Table as RichTable

        out = RichTable(title=self.caption or None)
        for name, a in zip(self.columns, self._aligns(), strict=True):
            out.add_column(name, justify="right" if a == "right" else "left")
        for r in self.rows:
            out.add_row(*self._cells(r))
        return out
