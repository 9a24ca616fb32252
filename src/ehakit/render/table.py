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


def compact(value: float | None, digits: int = 4, missing: str = "-") -> str:
    """:func:`number` with ``digits`` significant figures and a short exponent
    (``1.09e6``, not ``1.09e+06``): a terminal cell that fits a narrow column."""
    text = number(value, f".{digits}g", missing)
    if "e" in text and not text.endswith("inf"):
        mantissa, exponent = text.split("e")
        text = f"{mantissa}e{int(exponent)}"
    return text


@dataclass(frozen=True)
class Cell:
    """A cell with more than its text: ``css`` an HTML class (e.g. a ratio's ``match``),
    ``style`` a terminal style (rich: ``"bold"``, ``"red"``), ``header`` a row header
    (``<th scope="row">``), ``span`` / ``rowspan`` the columns / rows it covers in HTML
    (Markdown and the terminal repeat nothing: the covered cells are blank there);
    ``strong`` emphasises it in every format (Markdown ``**text**``, HTML ``<strong>``,
    bold in the terminal), e.g. a "no" the reader must not miss."""

    text: str
    css: str = ""
    style: str = ""
    header: bool = False
    span: int = 1
    rowspan: int = 1
    strong: bool = False


#: A position a spanning cell covers (in a row's layout).
_COVERED = object()


def _text(cell: Any) -> str:
    if isinstance(cell, Cell):
        return cell.text
    return cell if isinstance(cell, str) else number(cell)


def _markdown(cell: Any) -> str:
    text = _text(cell)
    return f"**{text}**" if isinstance(cell, Cell) and cell.strong and text else text


def _style(cell: Any) -> str:
    """A cell's terminal style (rich), ``bold`` added for a strong cell."""
    if not isinstance(cell, Cell):
        return ""
    return " ".join(s for s in (cell.style, "bold" if cell.strong else "") if s)


@dataclass
class Table:
    """A table: a header row and rows of cells (strings, numbers formatted with
    :func:`number`, or :class:`Cell`). ``align`` is one of ``"left"``, ``"right"`` per column
    (default left); ``caption`` is shown above it in the terminal and as the HTML caption;
    ``note`` is the terminal's caption below it (appended to the HTML caption). ``id`` and
    ``css`` are the HTML element's id and class; ``styles`` a terminal style per column
    (e.g. ``"dim"`` for reference values)."""

    columns: Sequence[str]
    rows: list[Sequence[Any]] = field(default_factory=list)
    align: Sequence[str] | None = None
    caption: str = ""
    note: str = ""
    id: str = ""
    css: str = ""
    styles: Sequence[str] | None = None
    sections: set[int] = field(default_factory=set)

    def __post_init__(self) -> None:
        rows, self.rows, self._busy = list(self.rows), [], [0] * len(self.columns)
        self._layout: list[list[Any]] = []
        for row in rows:
            self.add(*row)
        for name in ("align", "styles"):
            given = getattr(self, name)
            if given is not None and len(given) != len(self.columns):
                raise ValueError(f"{name} has {len(given)} entries for {len(self.columns)} columns")

    def add(self, *cells: Any) -> None:
        """Append one row (leave out the cells an earlier row's ``rowspan`` covers)."""
        free = [i for i, rows in enumerate(self._busy) if rows == 0]
        width = sum(c.span if isinstance(c, Cell) else 1 for c in cells)
        if width != len(free):
            covered = len(self.columns) - len(free)
            raise ValueError(
                f"a row has {width + covered} cells for {len(self.columns)} columns: {cells!r}"
            )
        placed: list[Any] = [_COVERED] * len(self.columns)
        busy = [max(rows - 1, 0) for rows in self._busy]
        at = 0
        for c in cells:
            span = c.span if isinstance(c, Cell) else 1
            placed[free[at]] = c
            for i in free[at : at + span]:
                busy[i] = (c.rowspan if isinstance(c, Cell) else 1) - 1
            at += span
        self._busy = busy
        self._layout.append(placed)
        self.rows.append(cells)

    def section(self) -> None:
        """End a group of rows: a rule in the terminal (nothing in Markdown or HTML)."""
        self.sections.add(len(self.rows) - 1)

    def _grid(self) -> list[list[Any]]:
        """Every row at full width, ``""`` where a cell spans or an earlier row covers."""
        return [["" if c is _COVERED else c for c in row] for row in self._layout]

    def _aligns(self) -> list[str]:
        return list(self.align) if self.align is not None else ["left"] * len(self.columns)

    def to_markdown(self) -> str:
        """GitHub-flavoured Markdown, one line per row (no trailing newline)."""
        rule = ["---:" if a == "right" else "---" for a in self._aligns()]
        lines = ["| " + " | ".join(self.columns) + " |", "|" + "|".join(rule) + "|"]
        lines += ["| " + " | ".join(_markdown(c) for c in r) + " |" for r in self._grid()]
        return "\n".join(lines)

    def to_html(self) -> str:
        """An HTML ``<table>`` (cells escaped; a :class:`Cell`'s class and spans kept)."""
        style = [' style="text-align:right"' if a == "right" else "" for a in self._aligns()]
        cols = zip(self.columns, style, strict=True)
        head = "".join(f"<th{s}>{html.escape(c)}</th>" for c, s in cols)
        body = []
        for row in self._layout:
            cells = []
            for column, c in enumerate(row):
                if c is _COVERED:
                    continue
                cell = c if isinstance(c, Cell) else Cell(_text(c))
                attrs = style[column]
                if cell.css:
                    attrs += f' class="{html.escape(cell.css)}"'
                if cell.span > 1:
                    attrs += f' colspan="{cell.span}"'
                if cell.rowspan > 1:
                    attrs += f' rowspan="{cell.rowspan}"'
                tag = "th" if cell.header else "td"
                scope = ' scope="row"' if cell.header else ""
                text = html.escape(cell.text)
                if cell.strong:
                    text = f"<strong>{text}</strong>"
                cells.append(f"<{tag}{scope}{attrs}>{text}</{tag}>")
            body.append("<tr>" + "".join(cells) + "</tr>")
        text = " ".join(t for t in (self.caption, self.note) if t)
        caption = f"<caption>{html.escape(text)}</caption>" if text else ""
        attrs = (f' id="{html.escape(self.id)}"' if self.id else "") + (
            f' class="{html.escape(self.css)}"' if self.css else ""
        )
        return (
            f"<table{attrs}>{caption}<thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table>"
        )

    def to_rich(self, compact: bool = False):
        """A :class:`rich.table.Table` for the terminal (a rule under the header).
        ``compact``: one space between columns, none at the edges, no wrapping (wide tables
        in 80 columns). Cell text is printed as it is (no rich markup)."""
        from rich import box
        from rich.table import Table as RichTable
        from rich.text import Text

        out = RichTable(
            title=self.caption or None,
            caption=self.note or None,
            box=box.SIMPLE_HEAD,
            padding=0 if compact else (0, 1),
            pad_edge=not compact,
        )
        styles = list(self.styles) if self.styles is not None else [""] * len(self.columns)
        for name, a, s in zip(self.columns, self._aligns(), styles, strict=True):
            out.add_column(name, justify="right" if a == "right" else "left", style=s or None,
                           no_wrap=compact)  # fmt: skip
        for i, r in enumerate(self._grid()):
            out.add_row(*(Text(_text(c), style=_style(c)) for c in r))
            if i in self.sections and i < len(self.rows) - 1:
                out.add_section()
        return out
