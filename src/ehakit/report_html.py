"""``report.html`` of ``ehakit reproduce``: one self-contained page a person can open.

Rendering only: everything it shows comes from the :func:`ehakit.report.results_document`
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

import base64
import json
from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

from ehakit.comparison.document import (
    RANKED,
    ensemble_verdict_line,
    probability_text,
    warning_lines,
)
from ehakit.outdir import write_text
from ehakit.report import MATCH_BAND, PAPER_KEYS, json_safe, verdict_line

INDEXES = tuple(PAPER_KEYS.values())  # Me_deg, mu_deg, sigma_deg
LABELS = {"Me_deg": "Me", "mu_deg": "μe", "sigma_deg": "σe"}

CSS = """
body { font: 15px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 70em;
       padding: 0 1em; color: #222; }
h1 { font-size: 1.6em; margin-bottom: 0.2em; } h2 { margin-top: 1.8em; }
.wide { overflow-x: auto; }
table { border-collapse: collapse; margin: 0.6em 0 1.2em; font-variant-numeric: tabular-nums; }
table.results { font-size: 0.88em; } table.bands { font-size: 0.82em; }
th, td { padding: 0.25em 0.45em; border-bottom: 1px solid #ddd; text-align: right; }
#provenance-table td { text-align: left; }
th:first-child, td:first-child { text-align: left; }
thead th { border-bottom: 2px solid #888; }
td.paper { color: #666; } td.match { background: #dff3df; font-weight: 600; }
td.off { background: #fbe3d6; } td.far { background: #f6c6c6; }
td.inside { background: #dff3df; font-weight: 600; } td.outside { background: #fbe3d6; }
tr.predicted th { font-style: italic; } table.bands td.band { white-space: nowrap; }
.summary li { margin: 0.25em 0; } td.name { text-align: left; }
caption { caption-side: bottom; text-align: left; color: #555; font-size: 0.9em; }
figure { margin: 1.5em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { color: #444; font-size: 0.95em; }
.verdict { margin: 0.3em 0; } .note { color: #555; font-size: 0.92em; }
pre { background: #f6f6f6; padding: 0.8em; overflow-x: auto; font-size: 0.85em; }
"""


def _num(value: Any, digits: int = 4) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return escape(str(value))


def _ratio_class(ratio: float | None) -> str:
    if ratio is None:
        return ""
    if abs(ratio - 1.0) <= MATCH_BAND:
        return "match"
    return "off" if 0.5 <= ratio <= 2.0 else "far"


def scenario_table(scenario: str, entries: Mapping[str, Any], number: int | None) -> str:
    """One of Tables 2-4: per controller, sim / paper / ratio of each index, then effort."""
    head = "".join(
        f"<th>{LABELS[k]} sim</th><th>{LABELS[k]} paper</th><th>{LABELS[k]} sim/paper</th>"
        for k in INDEXES
    )
    rows = []
    for controller, e in entries.items():
        paper = e.get("paper") or {}
        ratio = e.get("ratio") or {}
        if e.get("diverged"):
            cells = "".join(
                f"<td>{'diverged' if k == 'Me_deg' else ''}</td>"
                f"<td class='paper'>{_num(paper.get(k))}</td><td></td>"
                for k in INDEXES
            )
            at = e.get("diverged_at_s")
            cells += f"<td colspan='4'>at t = {_num(at)} s</td>"
        else:
            cells = "".join(
                f"<td>{_num(e.get(k))}</td><td class='paper'>{_num(paper.get(k))}</td>"
                f"<td class='{_ratio_class(ratio.get(k))}'>{_num(ratio.get(k), 3)}</td>"
                for k in INDEXES
            )
            cells += "".join(
                f"<td>{_num(e.get(k))}</td>" for k in ("rmse_deg", "u_max", "u_tv", "sat_frac")
            )
        rows.append(f"<tr><th scope='row'>{escape(controller)}</th>{cells}</tr>")
    title = f"Table {number} · {scenario}" if number else scenario
    return (
        f"<div class='wide'><table class='results' id='table-{escape(scenario)}'>"
        f"<caption>{escape(title)}. Me, μe, σe, RMSE in degrees over the index window; "
        "paper = measured on the real rig (never used by the simulation); sim/paper green "
        f"within ±{100 * MATCH_BAND:.0f} %, orange within a factor 2, red beyond. "
        "u_max and TV(u) in rad/s; sat = share of the window at the pump limit. The rig was "
        "chosen on the baselines' cells only: ESMOBC's row is a prediction.</caption>"
        f"<thead><tr><th>controller</th>{head}<th>RMSE</th><th>max|u|</th><th>TV(u)</th>"
        f"<th>sat</th></tr></thead><tbody>{''.join(rows)}</tbody></table></div>"
    )


def evidence_section(ensemble: Mapping[str, Any]) -> str:
    """What the evidence allows: the ensemble's summary sentences verbatim, its size and
    the gain readings it holds; or why no ensemble was run."""
    if not ensemble.get("members"):
        return f"<p id='no-ensemble'><b>No ensemble:</b> {escape(ensemble.get('reason', ''))}</p>"
    summary = "".join(f"<li>{escape(str(s))}</li>" for s in ensemble.get("summary") or [])
    readings = "; ".join(
        f"{escape(c)}: " + ", ".join(f"{escape(u)} {100 * w:.0f} %" for u, w in units.items())
        for c, units in (ensemble.get("readings") or {}).items()
    )
    return (
        f"<p>Ensemble <b>{escape(str(ensemble['name']))}</b>: {ensemble['members']} rigs "
        f"(effective {ensemble['effective_members']:.1f}), evidence "
        f"<b>{escape(ensemble.get('evidence') or '-')}</b>, base preset "
        f"<code>{escape(ensemble.get('base', ''))}</code>, varied: "
        f"{escape(', '.join(ensemble.get('parameters') or []) or '-')}.</p>"
        + (
            f"<ul class='summary'>{summary}</ul>"
            if summary
            else "<p class='note'>The ensemble's provenance carries no summary.</p>"
        )
        + (
            f"<p class='note'>Gain readings over the ensemble (weighted): {readings}.</p>"
            if readings
            else ""
        )
    )


def band_table(scenario: str, entries: Mapping[str, Any], number: int | None) -> str:
    """One scenario over the ensemble: per controller and index the default rig's value, the
    weighted 5-95 % band [median], the paper's value and its weighted quantile (green
    inside the band)."""
    head = "".join(
        f"<th>{LABELS[k]} default</th><th>{LABELS[k]} band 5–95 % [median]</th>"
        f"<th>{LABELS[k]} paper (q)</th>"
        for k in RANKED
    )
    rows = []
    for controller, entry in entries.items():
        cells = ""
        for key in RANKED:
            c = entry[key]
            where = c["paper_position"]
            css = "inside" if where == "inside" else "outside" if where else ""
            q = (
                ""
                if c["paper_quantile"] is None
                else f"<br><small>q {c['paper_quantile']:.2f}, {where}</small>"
            )
            cells += (
                f"<td>{_num(c['default_rig'], 3)}</td>"
                f"<td class='band'>{_num(c['low'], 3)}–{_num(c['high'], 3)} "
                f"[{_num(c['median'], 3)}]</td><td class='{css}'>{_num(c['paper'])}{q}</td>"
            )
        label = f"{controller} (prediction)" if entry["prediction"] else controller
        css = " class='predicted'" if entry["prediction"] else ""
        rows.append(f"<tr{css}><th scope='row'>{escape(label)}</th>{cells}</tr>")
    title = f"Table {number} · {scenario}" if number else scenario
    return (
        f"<div class='wide'><table class='bands' id='bands-{escape(scenario)}'>"
        f"<caption>{escape(title)} over the ensemble. Degrees over the index window. default: "
        "the default rig; band: weighted 5-95 % quantiles over the ensemble's rigs [median]; "
        "paper: measured on the real rig; q: the paper's value as a weighted quantile of the "
        "ensemble (green: inside the band). A prediction's cells (ESMOBC's) are never used by "
        "the calibration: its band is a forecast, the paper's value the test.</caption>"
        f"<thead><tr><th>controller</th>{head}</tr></thead><tbody>{''.join(rows)}</tbody>"
        "</table></div>"
    )


def ranking_table(ranking: Mapping[str, Any]) -> str:
    """Per scenario and controller, P(lowest) of each index over the ensemble; the paper's
    lowest is marked, with the probability that it is lowest in all three."""
    rows = []
    for scenario, rank in ranking.items():
        both = (rank.get("paper_lowest_in_all") or {}).get("probability")
        controllers = list(rank["Me"]["lowest"])
        for i, c in enumerate(controllers):
            cells = "".join(
                f"<td class='{'match' if rank[s].get('paper_lowest') == c else ''}'>"
                f"{probability_text(rank[s]['lowest'][c])}</td>"
                for s in RANKED.values()
            )
            first = (
                f"<th rowspan='{len(controllers)}' scope='rowgroup'>{escape(scenario)}</th>"
                if i == 0
                else ""
            )
            tail = (
                f"<td rowspan='{len(controllers)}'>{probability_text(both)}</td>" if i == 0 else ""
            )
            rows.append(f"<tr>{first}<td class='name'>{escape(c)}</td>{cells}{tail}</tr>")
    return (
        "<table id='ranking-table'><caption>Weighted share of the ensemble's rigs on which "
        "each controller has the lowest index; green: the controller the paper measured "
        "lowest; last column: the probability that the paper's lowest is lowest in all three "
        "indexes (the paper's ranking as a probability).</caption><thead><tr><th>scenario</th>"
        "<th>controller</th><th>P(lowest Me)</th><th>P(lowest μe)</th><th>P(lowest σe)</th>"
        f"<th>P(paper's lowest in all)</th></tr></thead><tbody>{''.join(rows)}</tbody></table>"
    )


def ensemble_provenance(ensemble: Mapping[str, Any]) -> list[str]:
    """The ensemble's provenance, diagnostics and members (in details) for the Provenance
    section; nothing without an ensemble."""
    if not ensemble.get("members"):
        return []
    rows = []
    for m in ensemble.get("member_runs") or []:
        changed = ", ".join(f"{k} = {_num(v)}" for k, v in m["overrides"].items())
        readings = ", ".join(f"{c}: {u}" for c, u in m["readings"].items())
        rows.append(
            f"<tr><td>{escape(m['member'])}</td><td>{_num(m['weight'], 3)}</td>"
            f"<td>{escape(changed)}</td><td>{escape(readings)}</td></tr>"
        )
    prov = {k: v for k, v in (ensemble.get("provenance") or {}).items() if k != "summary"}
    return [
        f"<h3>The ensemble <code>{escape(str(ensemble['name']))}</code></h3>",
        f"<p>{ensemble['members']} members from base preset "
        f"<code>{escape(ensemble.get('base', ''))}</code>, evidence "
        f"{escape(ensemble.get('evidence') or '-')}; simulated in "
        f"{_num(ensemble.get('seconds'), 3)} s.</p>",
        "<details><summary>Its provenance and diagnostics</summary>",
        f"<pre>{escape(json.dumps(json_safe(prov), indent=1))}</pre></details>",
        "<details><summary>Members (weight, changed rig values, gain readings)</summary>",
        "<table id='members'><thead><tr><th>member</th><th>weight</th><th>rig values</th>"
        f"<th>readings</th></tr></thead><tbody>{''.join(rows)}</tbody></table></details>",
    ]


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


def _figure(path: Path, caption: str) -> str:
    data = base64.b64encode(path.read_bytes()).decode("ascii")
    return (
        f"<figure id='fig-{escape(path.stem)}'><img alt='{escape(caption)}' "
        f"src='data:image/png;base64,{data}'><figcaption>{escape(caption)}</figcaption></figure>"
    )


def _departures(document: Mapping[str, Any]) -> str:
    deps = document.get("departures") or []
    if not deps:
        return "<p>None: this rig is Table 1 taken literally (the <code>table1</code> preset).</p>"
    rows = "".join(
        f"<tr><td><code>{escape(d['key'])}</code></td><td>{_num(d['table1'])}</td>"
        f"<td>{_num(d['rig'])}</td><td>{'Table 1 value' if d['in_table1'] else 'assumption'}"
        "</td></tr>"
        for d in deps
    )
    return (
        "<table id='departures'><thead><tr><th>parameter</th><th>table1</th><th>this rig</th>"
        f"<th>kind</th></tr></thead><tbody>{rows}</tbody></table>"
    )


def render(
    document: Mapping[str, Any],
    figures: Sequence[tuple[Path, str]],
    tables: Mapping[str, int | None] | None = None,
) -> str:
    """The page as a string. ``figures``: (PNG path, caption) pairs in display order;
    ``tables``: scenario -> the paper's table number."""
    tables = tables or {}
    rig = document["plant"]
    prov = dict(document.get("provenance") or {})
    verdicts = document.get("verdicts") or {}
    ensemble = document.get("ensemble") or {}
    has_ensemble = bool(ensemble.get("members"))
    lines = "".join(
        f"<p class='verdict'>{escape(verdict_line(s, v))}</p>" for s, v in verdicts.items()
    )
    body = [
        "<h1>ehakit reproduce: Nguyen &amp; Ahn 2023, Tables 2–4 and Figures 4–11</h1>",
        f"<p class='note'>Default rig <b>{escape(rig['name'])}</b>, ehakit "
        f"{escape(document['version'])}, seed {_num(document.get('seed'))}. The paper's "
        "numbers are its measurements on the real rig, printed beside the simulated ones; none "
        "of them feeds the simulation.</p>",
        "<h2 id='evidence'>What the evidence allows</h2>",
        evidence_section(ensemble),
        "<h2 id='verdict'>Verdict</h2>",
    ]
    if has_ensemble:
        body += [
            "<p class='note'>Over the ensemble: the probability of each controller having the "
            "lowest index, of the paper's ranking, and where the paper's measurements of the "
            "predicted controller fall in its band.</p>",
            *(
                f"<p class='verdict ensemble'>{escape(ensemble_verdict_line(s, ensemble))}</p>"
                for s in ensemble["ranking"]
            ),
        ]
    body += [
        f"<p class='note'>On the default rig ({escape(rig['name'])}): the lowest simulated value "
        "of each index, and which controller the paper measured lowest.</p>",
        lines,
    ]
    if has_ensemble:
        body.append("<h2 id='bands'>The comparison over the ensemble</h2>")
        for scenario, entries in ensemble["cells"].items():
            body.append(band_table(scenario, entries, tables.get(scenario)))
        body += ["<h2 id='ranking'>Ranking probabilities</h2>", ranking_table(ensemble["ranking"])]
    body.append(f"<h2 id='tables'>Default rig {escape(rig['name'])}: Tables 2–4</h2>")
    for scenario, entries in document["scenarios"].items():
        body.append(scenario_table(scenario, entries, tables.get(scenario)))
    warnings = collect_warnings(document)
    body.append("<h2 id='warnings'>Warnings</h2>")
    if warnings:
        body.append("<ul>" + "".join(f"<li>{escape(w)}</li>" for w in warnings) + "</ul>")
    else:
        body.append("<p>none</p>")
    body.append("<h2 id='figures'>Figures</h2>")
    body += [_figure(Path(path), caption) for path, caption in figures]
    seconds = prov.get("seconds") or {}
    rig_parameters = {k: rig[k] for k in ("plant", "sensor", "timing")}
    body += [
        "<h2 id='provenance'>Provenance</h2>",
        f"<p>Rig <b>{escape(rig['name'])}</b>: {escape(' '.join(rig['description'].split()))}</p>",
        "<h3>Where the rig departs from Table 1 (the <code>table1</code> preset)</h3>",
        _departures(document),
        "<table id='provenance-table'><tbody>"
        f"<tr><td>ehakit version</td><td>{escape(document['version'])}</td></tr>"
        f"<tr><td>seed</td><td>{_num(document.get('seed'))}</td></tr>"
        f"<tr><td>command</td><td><code>{escape(str(prov.get('command', '')))}</code></td></tr>"
        f"<tr><td>time taken</td><td>simulation {_num(seconds.get('simulation'), 3)} s, "
        f"total {_num(seconds.get('total'), 3)} s</td></tr>"
        f"<tr><td>Python, platform</td><td>{escape(str(prov.get('python', '')))}, "
        f"{escape(str(prov.get('platform', '')))}</td></tr>"
        f"<tr><td>paper values</td><td>{escape(document.get('paper_source', ''))}</td></tr>"
        "</tbody></table>",
        *ensemble_provenance(document.get("ensemble") or {}),
        "<details><summary>Controller settings (gains, observer, nominal model)</summary>",
        f"<pre>{escape(json.dumps(json_safe(document.get('controllers', {})), indent=1))}</pre>",
        "</details><details><summary>Rig parameters (plant, sensor, timing)</summary>",
        f"<pre>{escape(json.dumps(json_safe(rig_parameters), indent=1))}</pre></details>",
    ]
    return (
        "<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'>"
        "<meta name='viewport' content='width=device-width, initial-scale=1'>"
        f"<title>ehakit reproduce · {escape(rig['name'])}</title><style>{CSS}</style></head>"
        f"<body>{''.join(body)}</body></html>\n"
    )


def write_report(
    document: Mapping[str, Any],
    figures: Sequence[tuple[Path, str]],
    path: Path,
    tables: Mapping[str, int | None] | None = None,
) -> Path:
    """Write :func:`render` to ``path`` (UTF-8) and return it."""
    path = Path(path)
    write_text(path, render(document, figures, tables))
    return path
