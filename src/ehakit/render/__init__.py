"""One way to render what a report says: tables, figures and documents.

A report module builds its content (numbers, sentences, tables, figures) and hands it to
this layer, which alone knows the formats:

- :class:`Table`: rows of cells to Markdown, to an HTML ``<table>``, or to a terminal
  table (rich);
- :func:`number`: one rule for a number in a cell (``n/a`` for a missing value, ``inf``);
- :func:`save_png`: a matplotlib figure to a PNG file, the same size and resolution
  everywhere;
- :class:`Document`: headings, paragraphs, bullet lists, tables and figures, to Markdown
  (``report.md``) or to one self-contained HTML page with the figures embedded
  (``report.html``: opens offline).

Example::

    from ehakit.render import Document, Table, number

    doc = Document("Tuned esmobc")
    doc.heading("Settings")
    doc.table(Table(["setting", "tuned"], [["k1", number(91.2)]]))
    doc.bullets(["held-out Me halved: yes"])
    text, page = doc.to_markdown(), doc.to_html()

Reports on it: ``ehakit.analysis.report``, ``ehakit.tuning.report``, ``ehakit.ident.report``,
``ehakit.comparison``.
"""

from ehakit.render.document import Document
from ehakit.render.figure import save_png
from ehakit.render.table import Cell, Table, compact, number

__all__ = ["Cell", "Document", "Table", "compact", "number", "save_png"]
