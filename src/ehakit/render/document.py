"""Documents: a report's headings, text, lists, tables and figures, rendered to Markdown
or to one self-contained HTML page."""

from __future__ import annotations

import base64
import html
import re
from dataclasses import dataclass, field
from pathlib import Path

from ehakit.render.table import Table

_INLINE = [
    (re.compile(r"`([^`]+)`"), r"<code>\1</code>"),
    (re.compile(r"\*\*(.+?)\*\*"), r"<strong>\1</strong>"),
]
_STYLE = (
    "body{font-family:system-ui,sans-serif;max-width:72rem;margin:2rem auto;padding:0 1rem;"
    "line-height:1.45}table{border-collapse:collapse;margin:1rem 0}"
    "th,td{border:1px solid #ccc;padding:.25rem .5rem}th{background:#f3f3f3}"
    "figure img{max-width:100%}code{background:#f3f3f3;padding:0 .2rem}"
)


def _inline_html(text: str) -> str:
    """Escape ``text`` and turn its inline Markdown (``code``, **bold**) into HTML."""
    out = html.escape(text, quote=False)
    for pattern, repl in _INLINE:
        out = pattern.sub(repl, out)
    return out


@dataclass
class _Block:
    kind: str  # heading, paragraph, bullets, table, figure, details
    text: str = ""
    level: int = 2
    items: list[str] = field(default_factory=list)
    table: Table | None = None
    path: Path | None = None
    id: str = ""
    css: str = ""
    pre: str = ""


def _attrs(block: _Block) -> str:
    """The HTML ``id`` and ``class`` attributes of a block."""
    out = f' id="{html.escape(block.id)}"' if block.id else ""
    return out + (f' class="{html.escape(block.css)}"' if block.css else "")


@dataclass
class Document:
    """A report as a sequence of blocks, built in order; ``title`` is its level-1 heading.

    Text may use inline Markdown (``code``, **bold**), which the HTML rendering keeps.
    Figures are PNG files: linked by a relative path in Markdown (``relative_to``), embedded
    as data in HTML so that the page opens offline. ``id`` and ``css`` of a block are its
    HTML id and class (anchors, and the page's own ``style`` sheet, which replaces the
    default one if given).
    """

    title: str
    blocks: list[_Block] = field(default_factory=list)
    style: str = ""

    def heading(self, text: str, level: int = 2, id: str = "") -> Document:
        """A section heading (level 2 by default; 1 is the title's)."""
        self.blocks.append(_Block("heading", text=text, level=level, id=id))
        return self

    def paragraph(self, text: str, id: str = "", css: str = "") -> Document:
        """A paragraph (one line in Markdown)."""
        self.blocks.append(_Block("paragraph", text=text, id=id, css=css))
        return self

    def bullets(self, items: list[str], css: str = "") -> Document:
        """A bullet list (nothing if ``items`` is empty)."""
        if items:
            self.blocks.append(_Block("bullets", items=list(items), css=css))
        return self

    def table(self, table: Table) -> Document:
        """A table."""
        self.blocks.append(_Block("table", table=table))
        return self

    def figure(self, path: str | Path, caption: str = "", id: str = "") -> Document:
        """A PNG figure already written (:func:`ehakit.render.save_png`)."""
        self.blocks.append(_Block("figure", text=caption, path=Path(path), id=id))
        return self

    def details(self, summary: str, pre: str = "", table: Table | None = None) -> Document:
        """A block a reader unfolds (HTML ``<details>``): preformatted text (e.g. JSON)
        and/or a table under a one-line ``summary``; in Markdown a bold line above them."""
        self.blocks.append(_Block("details", text=summary, pre=pre, table=table))
        return self

    def to_markdown(self, relative_to: str | Path | None = None) -> str:
        """The document as Markdown; blocks separated by blank lines, one trailing newline
        (no level-1 heading if the title is empty: a part of a larger file).
        Figure links are relative to ``relative_to`` (the folder of the ``.md``) if given."""
        parts = [f"# {self.title}"] if self.title else []
        for b in self.blocks:
            if b.kind == "heading":
                parts.append(f"{'#' * b.level} {b.text}")
            elif b.kind == "paragraph":
                parts.append(b.text)
            elif b.kind == "bullets":
                parts.append("\n".join(f"- {item}" for item in b.items))
            elif b.kind == "table" and b.table is not None:
                parts.append(b.table.to_markdown())
            elif b.kind == "figure" and b.path is not None:
                link = b.path.relative_to(relative_to) if relative_to else b.path
                parts.append(f"![{b.text}]({link.as_posix()})")
            elif b.kind == "details":
                parts.append(f"**{b.text}**")
                if b.pre:
                    parts.append(f"```\n{b.pre}\n```")
                if b.table is not None:
                    parts.append(b.table.to_markdown())
        return "\n\n".join(parts) + "\n"

    def to_html(self) -> str:
        """One self-contained HTML page (styles inline, figures embedded as base64 PNG)."""
        body = [f"<h1>{_inline_html(self.title)}</h1>"]
        for b in self.blocks:
            if b.kind == "heading":
                level = min(max(b.level, 1), 6)
                body.append(f"<h{level}{_attrs(b)}>{_inline_html(b.text)}</h{level}>")
            elif b.kind == "paragraph":
                body.append(f"<p{_attrs(b)}>{_inline_html(b.text)}</p>")
            elif b.kind == "bullets":
                items = "".join(f"<li>{_inline_html(i)}</li>" for i in b.items)
                body.append(f"<ul{_attrs(b)}>{items}</ul>")
            elif b.kind == "table" and b.table is not None:
                body.append(b.table.to_html())
            elif b.kind == "figure" and b.path is not None:
                data = base64.b64encode(b.path.read_bytes()).decode("ascii")
                caption = f"<figcaption>{_inline_html(b.text)}</figcaption>" if b.text else ""
                alt = html.escape(b.text or b.path.name)
                body.append(f'<figure{_attrs(b)}><img alt="{alt}" '
                            f'src="data:image/png;base64,{data}">{caption}</figure>')  # fmt: skip
            elif b.kind == "details":
                pre = f"<pre>{html.escape(b.pre, quote=False)}</pre>" if b.pre else ""
                table = b.table.to_html() if b.table is not None else ""
                body.append(f"<details><summary>{_inline_html(b.text)}</summary>{pre}{table}"
                            "</details>")  # fmt: skip
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            '<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>{html.escape(self.title)}</title><style>{self.style or _STYLE}</style>"
            "</head>"
            "<body>\n" + "\n".join(body) + "\n</body></html>\n"
        )

    def write_markdown(self, path: str | Path) -> Path:
        """Write :meth:`to_markdown` (figure links relative to the file's folder)."""
        p = Path(path)
        p.write_text(self.to_markdown(relative_to=p.parent))
        return p

    def write_html(self, path: str | Path) -> Path:
        """Write :meth:`to_html`."""
        p = Path(path)
        p.write_text(self.to_html())
        return p
