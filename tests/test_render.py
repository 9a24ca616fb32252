"""The rendering layer (ehakit.render): tables, numbers, figures and documents."""

from __future__ import annotations

import math

import pytest

from ehakit.render import Cell, Document, Table, compact, number, save_png


def test_number_has_one_rule_for_missing_and_infinite_values():
    assert number(None) == "n/a" and number(math.nan) == "n/a"
    assert number(math.inf) == "inf" and number(-math.inf) == "-inf"
    assert number(0.123456) == "0.1235" and number(0.5, ".0%") == "50%"


def test_table_renders_the_same_cells_to_markdown_html_and_terminal():
    t = Table(["index", "value"], align=["left", "right"], caption="Me <deg>")
    t.add("Me", 0.4426)
    t.add("mu & sigma", None)
    assert t.to_markdown().splitlines() == [
        "| index | value |",
        "|---|---:|",
        "| Me | 0.4426 |",
        "| mu & sigma | n/a |",
    ]
    html = t.to_html()
    assert "<caption>Me &lt;deg&gt;</caption>" in html and "mu &amp; sigma" in html
    assert html.count("<tr>") == 3 and 'style="text-align:right"' in html
    from rich.console import Console

    console = Console(width=60, record=True)
    console.print(t.to_rich())
    text = console.export_text()
    assert "0.4426" in text and "n/a" in text


def test_table_refuses_a_row_of_the_wrong_width():
    with pytest.raises(ValueError, match="2 cells for 3 columns"):
        Table(["a", "b", "c"], [["1", "2"]])


def test_document_renders_markdown_and_a_self_contained_html_page(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    (tmp_path / "figures").mkdir()
    png = save_png(fig, tmp_path / "figures" / "line.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not plt.fignum_exists(fig.number)  # closed

    doc = Document("Report of `pid`")
    doc.heading("Results").paragraph("**Verdict.** PID <is> slower.")
    doc.bullets(["one", "two"]).bullets([])
    doc.table(Table(["a"], [["1"]]))
    doc.figure(png, "a line")
    md = doc.write_markdown(tmp_path / "report.md").read_text()
    assert md.startswith("# Report of `pid`\n\n## Results\n\n**Verdict.** PID <is> slower.")
    assert "- one\n- two" in md and "| a |\n|---|\n| 1 |" in md
    assert "![a line](figures/line.png)" in md and md.endswith("\n")
    page = doc.write_html(tmp_path / "report.html").read_text()
    assert "<code>pid</code>" in page and "<strong>Verdict.</strong> PID &lt;is&gt; slower." in page
    assert "data:image/png;base64," in page and "figures/line.png" not in page
    assert "http://" not in page and "https://" not in page  # opens offline


def test_compact_numbers_keep_significant_figures_and_a_short_exponent():
    assert compact(1.0912e6) == "1.091e6" and compact(2.5e-7, 3) == "2.5e-7"
    assert compact(0.44261, 3) == "0.443" and compact(None) == "-" and compact(math.inf) == "inf"


def test_cells_keep_their_class_spans_and_row_header_in_html_and_blank_elsewhere():
    t = Table(["scenario", "controller", "P", "all"], id="ranking", css="bands")
    t.add(Cell("slow", header=True, rowspan=2), "pid", Cell("0.75", css="match"),
          Cell("0.50", rowspan=2))  # fmt: skip
    t.add("stw", "0.25")
    t.add(Cell("fast", header=True), Cell("diverged at 1.5 s", span=3, style="red"))
    html = t.to_html()
    assert '<table id="ranking" class="bands">' in html
    assert '<th scope="row" rowspan="2">slow</th>' in html and '<td class="match">0.75</td>' in html
    assert "<tr><td>stw</td><td>0.25</td></tr>" in html and 'colspan="3"' in html
    assert t.to_markdown().splitlines()[2:] == [
        "| slow | pid | 0.75 | 0.50 |",
        "|  | stw | 0.25 |  |",
        "| fast | diverged at 1.5 s |  |  |",
    ]
    t.add(Cell("x", rowspan=2), "a", "b", "c")
    with pytest.raises(ValueError, match="5 cells for 4 columns"):
        t.add("a", "b", "c", "d")  # the first column is covered by x: three cells, not four
    t.add("a", "b", "c")
    from rich.console import Console

    console = Console(width=80, record=True)
    t.section()
    console.print(t.to_rich(compact=True))
    assert "diverged at 1.5 s" in console.export_text()


def test_document_blocks_carry_ids_classes_and_folded_details():
    doc = Document("", style="p.note{color:#555}")
    doc.heading("Warnings", id="warnings").bullets(["pump limit"], css="summary")
    doc.paragraph("none", id="no-warning", css="note")
    doc.details("Settings", pre='{"k1": 91.2} <raw>', table=Table(["a"], [["1"]], id="t"))
    page = doc.to_html()
    assert '<h2 id="warnings">Warnings</h2><ul class="summary">' in page.replace("\n", "")
    assert '<p id="no-warning" class="note">none</p>' in page and "p.note{color:#555}" in page
    assert '<details><summary>Settings</summary><pre>{"k1": 91.2} &lt;raw&gt;</pre>' in page
    md = doc.to_markdown()
    assert md.startswith("## Warnings\n\n- pump limit")  # no title: part of a larger file
    assert '**Settings**\n\n```\n{"k1": 91.2} <raw>\n```\n\n| a |' in md


def test_a_strong_cell_is_bold_in_markdown_html_and_the_terminal():
    t = Table(["parameter", "identifiable"], [["tau1", Cell("no", strong=True)], ["Dp", "yes"]])
    t.add("Ct", Cell("", strong=True))  # nothing to emphasise: no empty ** **
    assert t.to_markdown().splitlines()[2:] == [
        "| tau1 | **no** |",
        "| Dp | yes |",
        "| Ct |  |",
    ]
    assert "<td><strong>no</strong></td>" in t.to_html() and "<td>yes</td>" in t.to_html()
    from rich.console import Console

    console = Console(width=60, record=True, force_terminal=True, color_system="standard")
    console.print(t.to_rich())
    assert "\x1b[1mno" in console.export_text(styles=True)  # bold
    assert "\x1b[1myes" not in console.export_text(styles=True)
