"""``report.html`` of ``ehakit reproduce``: one self-contained page a person can open.

Rendering only: everything it shows comes from the :func:`ehakit.report.results_document`
(the same data as ``results.json``) and the PNG files of the figures, which are embedded
as base64 ``data:`` URIs. No script, no stylesheet or font from the network: the file can
be mailed or opened offline. Sections: the verdict per scenario, Tables 2-4 (simulated
beside the paper's measurement and the ratio per cell), the warnings, the figures and the
provenance (rig and where it departs from Table 1, controller settings, version, seed,
time taken).
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping, Sequence
from html import escape
from pathlib import Path
from typing import Any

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
table.results { font-size: 0.88em; }
th, td { padding: 0.25em 0.45em; border-bottom: 1px solid #ddd; text-align: right; }
#provenance-table td { text-align: left; }
th:first-child, td:first-child { text-align: left; }
thead th { border-bottom: 2px solid #888; }
td.paper { color: #666; } td.match { background: #dff3df; font-weight: 600; }
td.off { background: #fbe3d6; } td.far { background: #f6c6c6; }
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


def collect_warnings(document: Mapping[str, Any]) -> list[str]:
    """Every warning the run produced: the document's ``warnings`` list, any per-run
    ``warnings`` and each diverged run."""
    out = [str(w) for w in document.get("warnings") or []]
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
    lines = "".join(
        f"<p class='verdict'>{escape(verdict_line(s, v))}</p>" for s, v in verdicts.items()
    )
    body = [
        "<h1>ehakit reproduce: Nguyen &amp; Ahn 2023, Tables 2–4 and Figures 4–11</h1>",
        f"<p class='note'>Rig <b>{escape(rig['name'])}</b>, ehakit {escape(document['version'])}"
        f", seed {_num(document.get('seed'))}. The paper's numbers are its measurements on the "
        "real rig, printed beside the simulated ones; none of them feeds the simulation.</p>",
        "<h2 id='verdict'>Verdict</h2>",
        "<p class='note'>Lowest simulated value of each index, and which controller the paper "
        "measured lowest.</p>",
        lines,
        "<h2 id='tables'>Tables 2–4</h2>",
    ]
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
