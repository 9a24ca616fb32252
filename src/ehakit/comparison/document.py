"""The ``ensemble`` part of ``results.json``, its verdicts and its tables (terminal, Markdown).

Built from :class:`~ehakit.comparison.members.EnsembleRuns` and the scenarios' paper values;
the default rig's values (:func:`ehakit.comparison.report.results_document`) are printed beside.
Formatting is :mod:`ehakit.render`'s; ``report.html`` is put together in
:mod:`ehakit.comparison.report_html`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ehakit.comparison.bands import (
    HIGH,
    LOW,
    band,
    effective_size,
    finite_or_none,
    lowest_probability,
    order_probability,
    weighted_share,
)
from ehakit.comparison.members import EnsembleRuns
from ehakit.estimation import ESTIMATES, EXPLAINS_NOTHING, PAPER_FIGURES, TARGET_LABELS
from ehakit.metrics import INDEXES
from ehakit.render import Cell, Table, compact, number
from ehakit.scenario import Scenario

#: The paper's three indexes, as results.json names them, and their short names.
RANKED = {"Me_deg": "Me", "mu_deg": "mu", "sigma_deg": "sigma"}
#: Controllers whose paper cells no calibration uses: their bands are predictions.
PREDICTED = ("esmobc",)
#: The shipped ensemble ``reproduce`` uses by default (the joint posterior).
DEFAULT_ENSEMBLE = "paper-evidence"


def _paper(scenario: Scenario, controller: str) -> dict[str, float]:
    from ehakit.comparison.report import paper_values

    return paper_values(scenario, controller) or {}


def _winners(values: np.ndarray) -> np.ndarray:
    """Per member (rows), the column with the lowest value (-1 if every value is NaN)."""
    filled = np.where(np.isfinite(values), values, np.inf)
    best = np.argmin(filled, axis=1)
    return np.where(np.isfinite(values).any(axis=1), best, -1)


def ranking(runs: EnsembleRuns, scenario: Scenario) -> dict[str, Any]:
    """Per index: P(each controller is lowest) over the ensemble (of every controller run),
    the paper's lowest and its probability, the paper's full order (of the controllers it
    measured) and its probability; and the probability that the paper's lowest is lowest
    of the controllers it measured in all three indexes."""
    si = runs.scenarios.index(scenario.name)
    w = runs.weights
    out: dict[str, Any] = {}
    measured = [c for c in runs.controllers if _paper(scenario, c)]
    joint = np.ones(len(w), dtype=bool)
    counted = np.ones(len(w), dtype=bool)
    for key, short in RANKED.items():
        values = runs.indexes[key][:, si, :]
        p = lowest_probability(values, w)
        entry: dict[str, Any] = {
            "lowest": dict(zip(runs.controllers, map(finite_or_none, p), strict=True))
        }
        paper = {c: _paper(scenario, c)[key] for c in measured}
        if paper:
            best = min(paper, key=paper.get)
            order = sorted(paper, key=paper.get)
            entry["paper_lowest"] = best
            entry["paper_lowest_probability"] = finite_or_none(p[runs.controllers.index(best)])
            entry["paper_order"] = order
            cols = [runs.controllers.index(c) for c in order]
            entry["paper_order_probability"] = finite_or_none(order_probability(values, w, cols))
            win = _winners(values[:, [runs.controllers.index(c) for c in measured]])
            joint &= win == measured.index(best)
            counted &= win >= 0
        out[short] = entry
    if measured and counted.any():
        bests = {out[s]["paper_lowest"] for s in RANKED.values()}
        out["paper_lowest_in_all"] = {
            "controllers": sorted(bests),
            "probability": float(w[joint & counted].sum() / w[counted].sum())
            if len(bests) == 1
            else None,
        }
    return out


def cells(runs: EnsembleRuns, scenario: Scenario, defaults: Mapping[str, Any]) -> dict:
    """Per controller and index: the default rig's value, the weighted band over the
    ensemble and where the paper's value falls in it (:class:`~ehakit.comparison.bands.Band`)."""
    si = runs.scenarios.index(scenario.name)
    out: dict[str, Any] = {}
    for ci, c in enumerate(runs.controllers):
        paper = _paper(scenario, c)
        entry: dict[str, Any] = {"prediction": c in PREDICTED and bool(paper)}
        for key in INDEXES:
            b = band(runs.indexes[key][:, si, ci], runs.weights, paper.get(key))
            entry[key] = {"default_rig": (defaults.get(c) or {}).get(key), **b.to_dict()}
        out[c] = entry
    return out


def warning_shares(runs: EnsembleRuns) -> dict[str, dict[str, Any]]:
    """Per scenario and controller: the weighted share of members on which the command is
    at the pump limit for more than :data:`~ehakit.sim.preflight.AT_LIMIT_SHARE` of the
    index window, and (ESMO controllers) on which each estimate's error ratio exceeds
    :data:`~ehakit.estimation.EXPLAINS_NOTHING`."""
    from ehakit.sim.preflight import AT_LIMIT_SHARE

    w = runs.weights
    out: dict[str, dict[str, Any]] = {}
    for si, s in enumerate(runs.scenarios):
        for ci, c in enumerate(runs.controllers):
            sat = runs.indexes["sat_frac"][:, si, ci]
            flags = np.where(np.isfinite(sat), sat > AT_LIMIT_SHARE, np.nan)
            entry: dict[str, Any] = {"at_limit_share": finite_or_none(weighted_share(flags, w))}
            ratios = {k: runs.estimates[k][:, si, ci] for k in ESTIMATES}
            if any(np.isfinite(r).any() for r in ratios.values()):
                entry["estimate_misses_share"] = {
                    k: finite_or_none(
                        weighted_share(np.where(np.isfinite(r), r > EXPLAINS_NOTHING, np.nan), w)
                    )
                    for k, r in ratios.items()
                }
                entry["estimate_ratio_median"] = {
                    k: float(np.nanmedian(r)) if np.isfinite(r).any() else None
                    for k, r in ratios.items()
                }
            out.setdefault(s, {})[c] = entry
    return out


def warning_lines(section: Mapping[str, Any]) -> list[str]:
    """The ensemble's warnings as sentences (the report's Warnings, the terminal)."""
    from ehakit.sim.preflight import AT_LIMIT_SHARE

    out = []
    n = section["members"]
    for s, entries in section["warnings"].items():
        for c, e in entries.items():
            share = e["at_limit_share"]
            if share is not None and share > 0:
                out.append(
                    f"over the ensemble, {s}/{c}: the command sits at the pump limit for more "
                    f"than {100 * AT_LIMIT_SHARE:.0f} % of the index window on "
                    f"{100 * share:.0f} % of the {n} rigs (weighted)"
                )
            for k, share in (e.get("estimate_misses_share") or {}).items():
                if share is not None and share > 0:
                    out.append(
                        f"over the ensemble, {s}/{c}: the ESMO's estimate {k} (cf. Fig. "
                        f"{PAPER_FIGURES[k]}) misses {TARGET_LABELS[k]} by more than "
                        f"{EXPLAINS_NOTHING:g} x its rms on {100 * share:.0f} % of the rigs "
                        f"(median ratio {e['estimate_ratio_median'][k]:.2f})"
                    )
    for p in section["problems"]:
        out.append(
            f"over the ensemble, member {p['member']} {p['scenario']}/{p['controller']} "
            f"{p['kind']}: {p['reason']}"
        )
    return out


def member_rows(runs: EnsembleRuns) -> list[dict[str, Any]]:
    """Every member: name, weight, changed rig values, readings and every run's numbers."""
    rows = []
    for i, m in enumerate(runs.ensemble.members):
        scen: dict[str, Any] = {}
        for si, s in enumerate(runs.scenarios):
            for ci, c in enumerate(runs.controllers):
                entry = {k: runs.indexes[k][i, si, ci] for k in INDEXES}
                if np.isfinite([runs.estimates[k][i, si, ci] for k in ESTIMATES]).any():
                    entry["estimate_ratios"] = {k: runs.estimates[k][i, si, ci] for k in ESTIMATES}
                scen.setdefault(s, {})[c] = entry
        rows.append({
            "member": m.name, "weight": float(runs.weights[i]),
            "log_posterior": m.log_posterior, "overrides": dict(m.overrides),
            "readings": dict(runs.readings[i]), "scenarios": scen,
        })  # fmt: skip
    return rows


def reading_shares(runs: EnsembleRuns) -> dict[str, dict[str, float]]:
    """Per controller: the weighted share of members reading its gains in each unit."""
    out: dict[str, dict[str, float]] = {}
    for w, readings in zip(runs.weights, runs.readings, strict=True):
        for c, unit in readings.items():
            out.setdefault(c, {}).setdefault(unit, 0.0)
            out[c][unit] += float(w)
    return out


def ensemble_section(
    runs: EnsembleRuns, scenarios: Sequence[Scenario], defaults: Mapping[str, Mapping[str, Any]]
) -> dict[str, Any]:
    """The ``ensemble`` entry of results.json. ``defaults[scenario][controller]`` holds the
    default rig's indexes (results.json's ``scenarios``)."""
    ens = runs.ensemble
    prov = dict(ens.provenance)
    section: dict[str, Any] = {
        "name": runs.source,
        "base": ens.base,
        "evidence": ens.evidence,
        "parameters": list(ens.parameters),
        "members": len(ens.members),
        "effective_members": effective_size(runs.weights),
        "band": [LOW, HIGH],
        "summary": [str(s) for s in prov.get("summary") or []],
        "diagnostics": prov.get("diagnostics"),
        "provenance": prov,
        "readings": reading_shares(runs),
        "predicted_controllers": [c for c in PREDICTED if c in runs.controllers],
        "cells": {s.name: cells(runs, s, defaults.get(s.name, {})) for s in scenarios},
        "ranking": {s.name: ranking(runs, s) for s in scenarios},
        "warnings": warning_shares(runs),
        "problems": list(runs.problems),
        "seconds": runs.seconds,
        "member_runs": member_rows(runs),
    }
    section["warning_lines"] = warning_lines(section)
    return section


def no_ensemble_section(reason: str) -> dict[str, Any]:
    """The ``ensemble`` entry when none was run: why (no ensemble installed, or
    ``--ensemble none``)."""
    return {"name": None, "members": 0, "reason": reason, "summary": []}


# ---------------------------------------------------------------------------------------
# Verdicts and tables
# ---------------------------------------------------------------------------------------


def ensemble_verdict_line(scenario: str, section: Mapping[str, Any]) -> str:
    """One line: the probability of each controller being lowest per index, the paper's
    winner's probability, and where the held-out predictions put the paper's values."""
    rank = section["ranking"][scenario]
    parts = []
    for short in RANKED.values():
        probs = rank[short]["lowest"]
        known = {c: p for c, p in probs.items() if p is not None}
        shown = ", ".join(
            f"{c} {p:.2f}" for c, p in sorted(known.items(), key=lambda kv: -kv[1]) if p > 0
        )
        parts.append(f"P(lowest {short}) {shown or 'none finished'}")
    text = f"{scenario}, over {section['members']} rigs: " + "; ".join(parts)
    both = rank.get("paper_lowest_in_all") or {}
    if both.get("probability") is not None:
        text += (
            f"; the paper's ranking ({both['controllers'][0]} lowest of the controllers it "
            f"measured, in Me, mu and sigma) has probability {both['probability']:.2f}"
        )
    for c in section["predicted_controllers"]:
        cell = section["cells"][scenario][c]
        where = [cell[k]["paper_position"] for k in RANKED]
        inside = sum(p == "inside" for p in where)
        text += f"; the paper's {c} (prediction) is inside its band in {inside} of {len(where)}"
    return text


def probability_text(p: float | None) -> str:
    """A probability with two decimals, ``-`` if no member gave one."""
    return number(p, ".2f", "-")


def _f(value: float | None, digits: int = 3) -> str:
    return compact(value, digits)


def _paper_cell(cell: Mapping[str, Any]) -> tuple[str, str]:
    """The paper's value (four decimals, as the paper prints) and its quantile q."""
    q = cell["paper_quantile"]
    return number(cell["paper"], ".4f", "-"), number(q, ".2f", "-")


def band_table(scenario: Scenario, section: Mapping[str, Any], rig_name: str = ""):
    """A :class:`rich.table.Table` of one scenario over the ensemble: per controller and
    index the default rig's value, the 5-95 % band and median, the paper's value, its
    weighted quantile in the band and whether it lies inside. Fits 80 columns."""
    entries = section["cells"][scenario.name]
    number_ = scenario.paper_table
    title = f"Table {number_} · {scenario.name}" if number_ else scenario.name
    table = Table(
        ["", "", "default", "5 %", "med", "95 %", "paper", "q", "where"],
        align=["left", "left"] + ["right"] * 6 + ["left"],
        caption=f"{title} over the ensemble ({section['members']} rigs)",
        note=f"default = rig {rig_name}; 5 %-95 %: weighted band over the ensemble, "
        "med its median; paper = measured on the real rig, q its weighted quantile in the "
        "ensemble. Prediction: a controller whose paper cells no calibration used. Degrees.",
    )
    for c, entry in entries.items():
        label = f"{c} (prediction)" if entry["prediction"] else c
        for key, short in RANKED.items():
            cell = entry[key]
            style = "bold" if cell["paper_position"] == "inside" else ""
            row = [label if short == "Me" else "", short, _f(cell["default_rig"]),
                   _f(cell["low"]), _f(cell["median"]), _f(cell["high"]), *_paper_cell(cell),
                   cell["paper_position"] or "-"]  # fmt: skip
            table.add(*(Cell(text, style=style) for text in row))
        table.section()
    return table.to_rich(compact=True)


def ranking_table(section: Mapping[str, Any]):
    """A :class:`rich.table.Table`: per scenario and controller, the probability over the
    ensemble of the lowest Me, mu and sigma; * marks the paper's lowest."""
    table = Table(
        ["scenario", "controller", "P(Me)", "P(mu)", "P(sigma)", "P(paper's, all)"],
        align=["left", "left", "right", "right", "right", "right"],
        caption=f"Who is lowest, over the ensemble ({section['members']} rigs)",
        note="P(lowest): weighted share of rigs on which the controller has the lowest "
        "index; * the paper's lowest. Last column: P(the paper's lowest is lowest in all three).",
    )
    for s, rank in section["ranking"].items():
        both = (rank.get("paper_lowest_in_all") or {}).get("probability")
        for i, c in enumerate(rank["Me"]["lowest"]):
            cells_ = []
            for short in RANKED.values():
                p = rank[short]["lowest"][c]
                star = "*" if rank[short].get("paper_lowest") == c else ""
                cells_.append(f"{star}{probability_text(p)}")
            table.add(s if i == 0 else "", c, *cells_, probability_text(both) if i == 0 else "")
        table.section()
    return table.to_rich()


def ensemble_markdown(section: Mapping[str, Any]) -> str:
    """The ensemble's summary, bands and ranking probabilities as Markdown
    (:class:`ehakit.render.Table`)."""
    if not section.get("members"):
        return f"No ensemble: {section.get('reason', '')}\n"
    bands = Table(
        ["scenario", "controller", "index", "default rig", "band 5-95 % [median]", "paper",
         "q", "where"],
        align=["left", "left", "left", "right", "left", "right", "right", "left"],
    )  # fmt: skip
    for s, entries in section["cells"].items():
        for c, entry in entries.items():
            label = f"{c} (prediction)" if entry["prediction"] else c
            for key, short in RANKED.items():
                cell = entry[key]
                bands.add(
                    s, label, short, _f(cell["default_rig"]),
                    f"{_f(cell['low'])}-{_f(cell['high'])} [{_f(cell['median'])}]",
                    *_paper_cell(cell), cell["paper_position"] or "-",
                )  # fmt: skip
    ranks = Table(
        ["scenario", "controller", "P(lowest Me)", "P(lowest mu)", "P(lowest sigma)"],
        align=["left", "left", "right", "right", "right"],
    )
    for s, rank in section["ranking"].items():
        for c in rank["Me"]["lowest"]:
            cells = []
            for short in RANKED.values():
                star = "*" if rank[short].get("paper_lowest") == c else ""
                cells.append(f"{star}{probability_text(rank[short]['lowest'][c])}")
            ranks.add(s, c, *cells)
    lines = [
        f"## Over the ensemble `{section['name']}` ({section['members']} rigs, effective "
        f"{section['effective_members']:.1f}; evidence: {section['evidence'] or '-'})",
        "",
        *(f"- {s}" for s in section["summary"]),
        "",
        "Per cell: the default rig's value, the weighted 5-95 % band over the ensemble "
        "[median], the paper's measurement and its weighted quantile q in the ensemble. "
        "Degrees. *Prediction*: cells no calibration used.",
        "",
        bands.to_markdown(),
        "",
        ranks.to_markdown(),
        "",
        "(* the paper's lowest)",
        "",
        *(f"- {ensemble_verdict_line(s, section)}" for s in section["ranking"]),
    ]
    return "\n".join(lines) + "\n"


__all__ = [
    "DEFAULT_ENSEMBLE",
    "PREDICTED",
    "RANKED",
    "band_table",
    "cells",
    "ensemble_markdown",
    "ensemble_section",
    "ensemble_verdict_line",
    "no_ensemble_section",
    "probability_text",
    "ranking",
    "ranking_table",
    "warning_lines",
    "warning_shares",
]
