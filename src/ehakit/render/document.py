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
    kind: str  # heading, paragraph, bullets, table, figure
    text: str = ""
    level: int = 2
    items: list[str] = field(default_factory=list)
    table: Table | None = None
    path: Path | None = None


@dataclass
class Document:
    """A report as a sequence of blocks, built in order; ``title`` is its level-1 heading.

    Text may use inline Markdown (``code``, **bold**), which the HTML rendering keeps.
    Figures are PNG files: linked by a relative path in Markdown (``relative_to``), embedded
    as data in HTML so that the page opens offline.
    """

    title: str
    blocks: list[_Block] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> Document:
        """A section heading (level 2 by default; 1 is the title's)."""
        self.blocks.append(_Block("heading", text=text, level=level))
        return self

    def paragraph(self, text: str) -> Document:
        """A paragraph (one line in Markdown)."""
        self.blocks.append(_Block("paragraph", text=text))
        return self

    def bullets(self, items: list[str]) -> Document:
        """A bullet list (nothing if ``items`` is empty)."""
        if items:
            self.blocks.append(_Block("bullets", items=list(items)))
        return self

    def table(self, table: Table) -> Document:
        """A table."""
        self.blocks.append(_Block("table", table=table))
        return self

    def figure(self, path: str | Path, caption: str = "") -> Document:
        """A PNG figure already written (:func:`ehakit.render.save_png`)."""
        self.blocks.append(_Block("figure", text=caption, path=Path(path)))
        return self

    def to_markdown(self, relative_to: str | Path | None = None) -> str:
        """The document as Markdown; blocks separated by blank lines, one trailing newline.
        Figure links are relative to ``relative_to`` (the folder of the ``.md``) if given."""
        parts = [f"# {self.title}"]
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
        return "\n\n".join(parts) + "\n"

    def to_html(self) -> str:
        """One self-contained HTML page (styles inline, figures embedded as base64 PNG)."""
        body = [f"<h1>{_inline_html(self.title)}</h1>"]
        for b in self.blocks:
            if b.kind == "heading":
                level = min(max(b.level, 1), 6)
                body.append(f"<h{level}>{_inline_html(b.text)}</h{level}>")
            elif b.kind == "paragraph":
                body.append(f"<p>{_inline_html(b.text)}</p>")
            elif b.kind == "bullets":
                body.append("<ul>" + "".join(f"<li>{_inline_html(i)}</li>" for i in b.items)
                            + "</ul>")  # fmt: skip
            elif b.kind == "table" and b.table is not None:
                body.append(b.table.to_html())
            elif b.kind == "figure" and b.path is not None:
                data = base64.b64encode(b.path.read_bytes()).decode("ascii")
                caption = f"<figcaption>{_inline_html(b.text)}</figcaption>" if b.text else ""
                alt = html.escape(b.text or b.path.name)
                body.append(f'<figure><img alt="{alt}" src="data:image/png;base64,{data}">'
                            f"{caption}</figure>")  # fmt: skip
        return (
            '<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f"<title>{html.escape(self.title)}</title><style>{_STYLE}</style></head>"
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
