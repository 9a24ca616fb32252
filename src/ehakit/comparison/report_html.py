"""``report.html`` of ``ehakit reproduce``: one self-contained page a person can open.

What the page says, not how it is formatted (that is :mod:`ehakit.render`'s
:class:`~ehakit.render.Document` and :class:`~ehakit.render.Table`): everything it shows
comes from the :func:`ehakit.comparison.report.results_document`
(the same data as ``results.json``, with its ``ensemble`` part from
:func:`ehakit.comparison.document.ensemble_section`) and the PNG files of the figures,
which are embedded as base64 ``data:`` URIs. No script, no stylesheet or font from the
network: the file can be mailed or opened offline. Sections: what the evidence allows (the
ensemble's summary, verbatim), the verdict per scenario (the ensemble first, then the
default rig), the comparison over the ensemble (bands, the paper's value and its quantile),
the ranking probabilities, the default rig's Tables 2-4 (simulated beside the paper's
measurement and the ratio per cell), the warnings, the figures and the provenance (rig and
where it departs from Table 1, the ensemble's provenance and members, controller settings,
version, seed, time taken).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from ehakit.comparison.document import (
    RANKED,
    ensemble_verdict_line,
    probability_text,
    warning_lines,
)
from ehakit.comparison.report import MATCH_BAND, PAPER_KEYS, json_safe, verdict_line
from ehakit.outdir import write_text
from ehakit.render import Cell, Document, Table, number

INDEXES = tuple(PAPER_KEYS.values())  # Me_deg, mu_deg, sigma_deg
LABELS = {"Me_deg": "Me", "mu_deg": "μe", "sigma_deg": "σe"}

CSS = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 70em;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { margin-top: 1.8em; }
table.results, table.bands { display: block; overflow-x: auto; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-variant-numeric: tabular-nums; }
table.results { font-size: 0.88em; } table.bands { font-size: 0.82em; }
th, td { padding: 0.25em 0.45em; border-bottom: 1px solid #ddd; text-align: right; }
#provenance-table td { text-align: left; }
th:first-child, td:first-child { text-align: left; }
code { background: #f3f3f3; padding: 0 0.2em; }
thead th { border-bottom: 2px solid #888; }
td.paper { color: #666; } td.match { background: #dff3df; font-weight: 600; }
td.off { background: #fbe3d6; } td.far { background: #f6c6c6; }
td.inside { background: #dff3df; font-weight: 600; } td.outside { background: #fbe3d6; }
th.predicted { font-style: italic; } table.bands td.band { white-space: nowrap; }
.summary li { margin: 0.25em 0; } td.name { text-align: left; }
caption { caption-side: bottom; text-align: left; color: #555; font-size: 0.9em; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { color: #444; font-size: 0.95em; }
.verdict { margin: 0.3em 0; } .note { color: #555; font-size: 0.92em; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
"""


def _num(value: Any, digits: int = 4) -> str:
    """A value in a cell: a float to ``digits`` significant figures, ``-`` if missing."""
    if isinstance(value, float) or value is None:
        return number(value, f".{digits}g", "-")
    return str(value)


def _ratio_class(ratio: float | None) -> str:
    if ratio is None:
        return ""
    if abs(ratio - 1.0) <= MATCH_BAND:
        return "match"
    return "off" if 0.5 <= ratio <= 2.0 else "far"


def scenario_table(scenario: str, entries: Mapping[str, Any], number: int | None) -> Table:
    """One of Tables 2-4: per controller, sim / paper / ratio of each index, then effort."""
    columns = ["controller"]
    for k in INDEXES:
        columns += [f"{LABELS[k]} sim", f"{LABELS[k]} paper", f"{LABELS[k]} sim/paper"]
    title = f"Table {number} · {scenario}" if number else scenario
    table = Table(
        [*columns, "RMSE", "max|u|", "TV(u)", "sat"],
        id=f"table-{scenario}",
        css="results",
        caption=f"{title}. Me, μe, σe, RMSE in degrees over the index window; "
        "paper = measured on the real rig (never used by the simulation); sim/paper green "
        f"within ±{100 * MATCH_BAND:.0f} %, orange within a factor 2, red beyond. "
        "u_max and TV(u) in rad/s; sat = share of the window at the pump limit. The rig was "
        "chosen on the baselines' cells only: ESMOBC's row is a prediction.",
    )
    for controller, e in entries.items():
        paper = e.get("paper") or {}
        ratio = e.get("ratio") or {}
        cells: list[Any] = [Cell(controller, header=True)]
        if e.get("diverged"):
            for k in INDEXES:
                first = "diverged" if k == "Me_deg" else ""
                cells += [first, Cell(_num(paper.get(k)), css="paper"), ""]
            cells.append(Cell(f"at t = {_num(e.get('diverged_at_s'))} s", span=4))
        else:
            for k in INDEXES:
                r = ratio.get(k)
                cells += [_num(e.get(k)), Cell(_num(paper.get(k)), css="paper"),
                          Cell(_num(r, 3), css=_ratio_class(r))]  # fmt: skip
            cells += [_num(e.get(k)) for k in ("rmse_deg", "u_max", "u_tv", "sat_frac")]
        table.add(*cells)
    return table


def evidence_section(doc: Document, ensemble: Mapping[str, Any]) -> None:
    """What the evidence allows: the ensemble's summary sentences verbatim, its size and
    the gain readings it holds; or why no ensemble was run."""
    if not ensemble.get("members"):
        doc.paragraph(f"**No ensemble:** {ensemble.get('reason', '')}", id="no-ensemble")
        return
    readings = "; ".join(
        f"{c}: " + ", ".join(f"{u} {100 * w:.0f} %" for u, w in units.items())
        for c, units in (ensemble.get("readings") or {}).items()
    )
    doc.paragraph(
        f"Ensemble **{ensemble['name']}**: {ensemble['members']} rigs "
        f"(effective {ensemble['effective_members']:.1f}), evidence "
        f"**{ensemble.get('evidence') or '-'}**, base preset `{ensemble.get('base', '')}`, "
        f"varied: {', '.join(ensemble.get('parameters') or []) or '-'}."
    )
    summary = [str(s) for s in ensemble.get("summary") or []]
    if summary:
        doc.bullets(summary, css="summary")
    else:
        doc.paragraph("The ensemble's provenance carries no summary.", css="note")
    if readings:
        doc.paragraph(f"Gain readings over the ensemble (weighted): {readings}.", css="note")


def band_table(scenario: str, entries: Mapping[str, Any], number: int | None) -> Table:
    """One scenario over the ensemble: per controller and index the default rig's value, the
    weighted 5-95 % band [median], the paper's value and its weighted quantile (green
    inside the band)."""
    columns = ["controller"]
    for k in RANKED:
        columns += [f"{LABELS[k]} default", f"{LABELS[k]} band 5–95 % [median]",
                    f"{LABELS[k]} paper (q)"]  # fmt: skip
    title = f"Table {number} · {scenario}" if number else scenario
    table = Table(
        columns,
        id=f"bands-{scenario}",
        css="bands",
        caption=f"{title} over the ensemble. Degrees over the index window. default: "
        "the default rig; band: weighted 5-95 % quantiles over the ensemble's rigs [median]; "
        "paper: measured on the real rig; q: the paper's value as a weighted quantile of the "
        "ensemble (green: inside the band). A prediction's cells (ESMOBC's) are never used by "
        "the calibration: its band is a forecast, the paper's value the test.",
    )
    for controller, entry in entries.items():
        label = f"{controller} (prediction)" if entry["prediction"] else controller
        cells: list[Any] = [
            Cell(label, header=True, css="predicted" if entry["prediction"] else "")
        ]
        for key in RANKED:
            c = entry[key]
            where = c["paper_position"]
            q = "" if c["paper_quantile"] is None else f" (q {c['paper_quantile']:.2f}, {where})"
            cells += [
                _num(c["default_rig"], 3),
                Cell(f"{_num(c['low'], 3)}–{_num(c['high'], 3)} [{_num(c['median'], 3)}]",
                     css="band"),
                Cell(f"{_num(c['paper'])}{q}",
                     css="inside" if where == "inside" else "outside" if where else ""),
            ]  # fmt: skip
        table.add(*cells)
    return table


def ranking_table(ranking: Mapping[str, Any]) -> Table:
    """Per scenario and controller, P(lowest) of each index over the ensemble; the paper's
    lowest is marked, with the probability that it is lowest in all three."""
    table = Table(
        ["scenario", "controller", "P(lowest Me)", "P(lowest μe)", "P(lowest σe)",
         "P(paper's lowest in all)"],
        id="ranking-table",
        caption="Weighted share of the ensemble's rigs on which each controller has the "
        "lowest index; green: the controller the paper measured lowest; last column: the "
        "probability that the paper's lowest is lowest in all three indexes (the paper's "
        "ranking as a probability).",
    )  # fmt: skip
    for scenario, rank in ranking.items():
        both = (rank.get("paper_lowest_in_all") or {}).get("probability")
        controllers = list(rank["Me"]["lowest"])
        n = len(controllers)
        for i, c in enumerate(controllers):
            cells = [
                Cell(probability_text(rank[s]["lowest"][c]),
                     css="match" if rank[s].get("paper_lowest") == c else "")
                for s in RANKED.values()
            ]  # fmt: skip
            if i == 0:
                table.add(Cell(scenario, header=True, rowspan=n), Cell(c, css="name"), *cells,
                          Cell(probability_text(both), rowspan=n))  # fmt: skip
            else:
                table.add(Cell(c, css="name"), *cells)
    return table


def ensemble_provenance(doc: Document, ensemble: Mapping[str, Any]) -> None:
    """The ensemble's provenance, diagnostics and members (in details) for the Provenance
    section; nothing without an ensemble."""
    if not ensemble.get("members"):
        return
    members = Table(["member", "weight", "rig values", "readings"], id="members")
    for m in ensemble.get("member_runs") or []:
        changed = ", ".join(f"{k} = {_num(v)}" for k, v in m["overrides"].items())
        readings = ", ".join(f"{c}: {u}" for c, u in m["readings"].items())
        members.add(m["member"], _num(m["weight"], 3), changed, readings)
    prov = {k: v for k, v in (ensemble.get("provenance") or {}).items() if k != "summary"}
    doc.heading(f"The ensemble `{ensemble['name']}`", level=3)
    doc.paragraph(
        f"{ensemble['members']} members from base preset `{ensemble.get('base', '')}`, "
        f"evidence {ensemble.get('evidence') or '-'}; simulated in "
        f"{_num(ensemble.get('seconds'), 3)} s."
    )
    doc.details("Its provenance and diagnostics", pre=json.dumps(json_safe(prov), indent=1))
    doc.details("Members (weight, changed rig values, gain readings)", table=members)


def collect_warnings(document: Mapping[str, Any]) -> list[str]:
    """Every warning the run produced: the document's ``warnings`` list (the default rig's
    runs), the ensemble's (shares of rigs), any per-run ``warnings`` and each diverged run."""
    out = [str(w) for w in document.get("warnings") or []]
    ensemble = document.get("ensemble") or {}
    if ensemble.get("members"):
        out += warning_lines(ensemble)
    for scenario, entries in document.get("scenarios", {}).items():
        for controller, e in entries.items():
            out += [f"{scenario}/{controller}: {w}" for w in e.get("warnings") or []]
            if e.get("diverged"):
                out.append(f"{scenario}/{controller} diverged: {e.get('divergence', '')}")
    return out


def _departures(doc: Document, document: Mapping[str, Any]) -> None:
    deps = document.get("departures") or []
    if not deps:
        doc.paragraph("None: this rig is Table 1 taken literally (the `table1` preset).")
        return
    table = Table(["parameter", "table1", "this rig", "kind"], id="departures")
    for d in deps:
        kind = "Table 1 value" if d["in_table1"] else "assumption"
        table.add(d["key"], _num(d["table1"]), _num(d["rig"]), kind)
    doc.table(table)


def page(
    document: Mapping[str, Any],
    figures: Sequence[tuple[Path, str]],
    tables: Mapping[str, int | None] | None = None,
) -> Document:
    """The page as a :class:`~ehakit.render.Document`. ``figures``: (PNG path, caption)
    pairs in display order; ``tables``: scenario -> the paper's table number."""
    tables = tables or {}
    rig = document["plant"]
    prov = dict(document.get("provenance") or {})
    ensemble = document.get("ensemble") or {}
    has_ensemble = bool(ensemble.get("members"))
    doc = Document(
        f"ehakit reproduce · {rig['name']}: Nguyen & Ahn 2023, Tables 2–4 and Figures 4–11",
        style=CSS,
    )
    doc.paragraph(
        f"Default rig **{rig['name']}**, ehakit {document['version']}, seed "
        f"{_num(document.get('seed'))}. The paper's numbers are its measurements on the real "
        "rig, printed beside the simulated ones; none of them feeds the simulation.",
        css="note",
    )
    doc.heading("What the evidence allows", id="evidence")
    evidence_section(doc, ensemble)
    doc.heading("Verdict", id="verdict")
    if has_ensemble:
        doc.paragraph(
            "Over the ensemble: the probability of each controller having the lowest index, "
            "of the paper's ranking, and where the paper's measurements of the predicted "
            "controller fall in its band.",
            css="note",
        )
        for s in ensemble["ranking"]:
            doc.paragraph(ensemble_verdict_line(s, ensemble), css="verdict ensemble")
    doc.paragraph(
        f"On the default rig ({rig['name']}): the lowest simulated value of each index, and "
        "which controller the paper measured lowest.",
        css="note",
    )
    for s, v in (document.get("verdicts") or {}).items():
        doc.paragraph(verdict_line(s, v), css="verdict")
    if has_ensemble:
        doc.heading("The comparison over the ensemble", id="bands")
        for scenario, entries in ensemble["cells"].items():
            doc.table(band_table(scenario, entries, tables.get(scenario)))
        doc.heading("Ranking probabilities", id="ranking")
        doc.table(ranking_table(ensemble["ranking"]))
    doc.heading(f"Default rig {rig['name']}: Tables 2–4", id="tables")
    for scenario, entries in document["scenarios"].items():
        doc.table(scenario_table(scenario, entries, tables.get(scenario)))
    warnings = collect_warnings(document)
    doc.heading("Warnings", id="warnings")
    if warnings:
        doc.bullets(warnings)
    else:
        doc.paragraph("none")
    doc.heading("Figures", id="figures")
    for path, caption in figures:
        doc.figure(path, caption, id=f"fig-{Path(path).stem}")
    seconds = prov.get("seconds") or {}
    rig_parameters = {k: rig[k] for k in ("plant", "sensor", "timing")}
    doc.heading("Provenance", id="provenance")
    doc.paragraph(f"Rig **{rig['name']}**: {' '.join(rig['description'].split())}")
    doc.heading("Where the rig departs from Table 1 (the `table1` preset)", level=3)
    _departures(doc, document)
    facts = Table(["what", "value"], id="provenance-table")
    facts.add("ehakit version", str(document["version"]))
    facts.add("seed", _num(document.get("seed")))
    facts.add("command", str(prov.get("command", "")))
    facts.add("time taken", f"simulation {_num(seconds.get('simulation'), 3)} s, "
              f"total {_num(seconds.get('total'), 3)} s")  # fmt: skip
    facts.add("Python, platform", f"{prov.get('python', '')}, {prov.get('platform', '')}")
    facts.add("paper values", str(document.get("paper_source", "")))
    doc.table(facts)
    ensemble_provenance(doc, ensemble)
    controllers = json.dumps(json_safe(document.get("controllers", {})), indent=1)
    doc.details("Controller settings (gains, observer, nominal model)", pre=controllers)
    doc.details("Rig parameters (plant, sensor, timing)",
                pre=json.dumps(json_safe(rig_parameters), indent=1))  # fmt: skip
    return doc


def render(
    document: Mapping[str, Any],
    figures: Sequence[tuple[Path, str]],
    tables: Mapping[str, int | None] | None = None,
) -> str:
    """The page as one self-contained HTML string (:meth:`ehakit.render.Document.to_html`)."""
    return page(document, figures, tables).to_html()


def write_report(
    document: Mapping[str, Any],
    figures: Sequence[tuple[Path, str]],
    path: Path,
    tables: Mapping[str, int | None] | None = None,
) -> Path:
    """Write :func:`render` to ``path`` (UTF-8, atomically) and return it."""
    path = Path(path)
    write_text(path, render(document, figures, tables))
    return path
