"""Held-out comparison of tuned and paper gains, written as Markdown and JSON.

The held-out set is the nominal rig plus ``holdout`` plant variations drawn from a random
stream the tuning never used (:data:`~ehakit.tuning.variations.HOLDOUT_STREAM`), with
noise seeds outside the tuning range, and it runs the **full** scenarios (40 s / 40 s /
10 s), not the shortened tuning ones. Every controller tuned with the same seed is judged
on the same held-out set, so the per-controller reports combine into ``summary.md``.

The issue's target is checked on the means over the held-out variations, per scenario:
tuned Me at most half the paper's, tuned mu_e and TV(u) no larger, and no tuned run
diverged. The share of variations on which the tuned Me is at most half the paper's Me of
the same variation is reported beside it (a paired, stricter reading).
"""

from __future__ import annotations

import datetime as _dt
import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ehakit import __version__, jsonio
from ehakit.control import Controller
from ehakit.params.rig import Rig
from ehakit.render import Document, Table, number
from ehakit.scenario import Scenario
from ehakit.tuning.objective import USED, Weights, score
from ehakit.tuning.stability import (
    LoopRule,
    StabilityRules,
    loop_radii,
    observer_slopes,
    observer_summary,
    sliding_points,
)
from ehakit.tuning.variations import (
    HOLDOUT_STREAM,
    SEED_BLOCK,
    Variation,
    nominal,
    sample_variations,
)

SHOWN = ("Me_deg", "mu_deg", "sigma_deg", "u_tv")
#: The issue's target, tuned / paper on the held-out means: Me at most halved, mu_e and
#: TV(u) no worse (the objective aims 5 % inside it, see ehakit.tuning.objective).
TARGET = {"Me_deg": 0.5, "mu_deg": 1.0, "u_tv": 1.0}
LABELS = {"Me_deg": "Me [deg]", "mu_deg": "mu_e [deg]", "sigma_deg": "sigma_e [deg]",
          "u_tv": "TV(u) [rad/s]"}  # fmt: skip
OBJECTIVE_TEXT = (
    "J = sum over scenarios of [ me + mu + w (max(0, me - g_me) + max(0, mu - g_mu) + "
    "max(0, tv - g_tv)) ], where me, mu, tv are the scenario's mean Me, mu_e and TV(u) over "
    "the plant variations divided by the paper ESMOBC's on the same runs"
)


def holdout_variations(seed: int, n: int, spread: float) -> list[Variation]:
    """The nominal rig and ``n`` held-out variations (never used in tuning)."""
    nom = nominal(SEED_BLOCK * int(seed) + SEED_BLOCK - 1, "nominal")
    return [nom, *sample_variations(n, seed, HOLDOUT_STREAM, spread)]


def run_holdout(
    controllers: Mapping[str, Controller],
    rig: Rig,
    scenarios: Sequence[Scenario],
    variations: Sequence[Variation],
    workers: int | None = None,
) -> list[dict]:
    """Simulate every controller x scenario x variation; one row dict per run."""
    from ehakit.sim.batch import RunSpec, simulate_batch

    keys = []
    specs = []
    for label, ctrl in controllers.items():
        for s in scenarios:
            for v in variations:
                keys.append((label, s.name, v.label))
                specs.append(RunSpec(ctrl, v.scenario(s), v.rig(rig), v.seed))
    table = simulate_batch(specs, workers=workers).table
    rows = []
    for (label, scen, var), (_, r) in zip(keys, table.iterrows(), strict=True):
        row = {"controller": label, "scenario": scen, "variation": var,
               "diverged": bool(r["diverged"])}  # fmt: skip
        row.update({k: (None if r["diverged"] else float(r[k])) for k in USED})
        rows.append(row)
    return rows


def _stats(rows: list[dict]) -> dict:
    ok = [r for r in rows if not r["diverged"]]
    out = {"n": len(rows), "diverged": len(rows) - len(ok)}
    for k in USED:
        vals = [r[k] for r in ok]
        out[k] = {"mean": float(np.mean(vals)) if vals else None,
                  "max": float(np.max(vals)) if vals else None}  # fmt: skip
    return out


def _within(ratio, limit) -> bool:
    return ratio is not None and ratio <= limit


def _ratio(a, b):
    return None if a is None or b in (None, 0) else float(a / b)


def summarize_holdout(
    rows: list[dict], scenarios: Sequence[str], weights: Weights, yardstick: str
) -> dict:
    """Per-scenario statistics, ratios, target checks and held-out J of each controller."""
    labels = list(dict.fromkeys(r["controller"] for r in rows))
    per: dict[str, dict] = {}
    for s in scenarios:
        entry: dict = {}
        for lab in labels:
            mine = [r for r in rows if r["controller"] == lab and r["scenario"] == s]
            var = [r for r in mine if r["variation"] != "nominal"]
            nom = [r for r in mine if r["variation"] == "nominal"]
            entry[lab] = {"variations": _stats(var), "nominal": nom[0] if nom else None}
        t, p = entry["tuned"]["variations"], entry["paper"]["variations"]
        ratios = {k: _ratio(t[k]["mean"], p[k]["mean"]) for k in SHOWN}
        tuned_rows = {r["variation"]: r for r in rows
                      if r["controller"] == "tuned" and r["scenario"] == s}  # fmt: skip
        paired = []
        for r in rows:
            if r["controller"] == "paper" and r["scenario"] == s and r["variation"] != "nominal":
                q = tuned_rows[r["variation"]]
                if not (r["diverged"] or q["diverged"]):
                    paired.append(q["Me_deg"] <= TARGET["Me_deg"] * r["Me_deg"])
        entry["ratios"] = ratios
        entry["target"] = {
            "Me_halved": _within(ratios["Me_deg"], TARGET["Me_deg"]),
            "mu_no_worse": _within(ratios["mu_deg"], TARGET["mu_deg"]),
            "tv_no_worse": _within(ratios["u_tv"], TARGET["u_tv"]),
            "no_divergence": t["diverged"] == 0,
            "paired_Me_halved_share": float(np.mean(paired)) if paired else None,
        }
        entry["target"]["met"] = all(
            entry["target"][k] for k in ("Me_halved", "mu_no_worse", "tv_no_worse",
                                          "no_divergence")
        )  # fmt: skip
        per[s] = entry
    J = {}
    for lab in labels:
        ratios = {}
        for s in scenarios:
            a, y = per[s][lab]["variations"], per[s][yardstick]["variations"]
            if a["diverged"] or a["Me_deg"]["mean"] is None:
                ratios = None
                break
            ratios[s] = {"Me": a["Me_deg"]["mean"] / y["Me_deg"]["mean"],
                         "mu": a["mu_deg"]["mean"] / y["mu_deg"]["mean"],
                         "tv": a["u_tv"]["mean"] / y["u_tv"]["mean"]}  # fmt: skip
        J[lab] = score(ratios, weights) if ratios else None
    return {
        "per_scenario": per,
        "J": J,
        "target_met": all(per[s]["target"]["met"] for s in scenarios),
    }


def _observer_summary(observer, slopes, ts: float) -> dict | None:
    """The ESMO's margins, or None for another observer (their margins are the ESMO's)."""
    from ehakit.observers.esmo import ESMO

    return observer_summary(observer, slopes, ts) if isinstance(observer, ESMO) else None


def stability_info(
    tuned: Controller,
    paper: Controller,
    rig: Rig,
    scenarios,
    rules: StabilityRules,
    loop: bool = True,
) -> dict:
    """Observer margins (both) and, if ``loop``, the linearised loop radii at the sliding
    points at Ts (information) and at ts_margin x Ts (the constraint)."""
    ts = rig.timing.sample_time
    slopes = observer_slopes(paper.model, scenarios, rig)
    points = sliding_points(scenarios)
    none = [None] * len(points)
    out = {
        "observer": {"tuned": _observer_summary(tuned.observer, slopes, ts),
                     "paper": _observer_summary(paper.observer, slopes, ts)},
        "loop_points": [{"angle_deg": math.degrees(a), "rate": v, "load_mass": m}
                        for a, v, m in points],
        "ts_margin": rules.ts_margin,
    }  # fmt: skip
    if loop:
        r_tuned, note = loop_radii(tuned, rig, points)
        r_paper, note_p = loop_radii(paper, rig, points)
        rule = LoopRule(paper, rig, scenarios, rules)
        m_tuned = rule.radii(tuned, points) if rule.applies else none
        out.update(
            loop_radius={"tuned": r_tuned, "paper": r_paper},
            loop_radius_margin={"tuned": m_tuned, "paper": rule.reference_radii},
            loop_note=note or note_p,
        )
    else:
        out.update(
            loop_radius={"tuned": none, "paper": none},
            loop_radius_margin={"tuned": none, "paper": none},
            loop_note="not computed (loop linearisation switched off)",
        )
    return out


def clean(obj):
    """JSON-safe copy: non-finite floats become None, numpy scalars Python ones."""
    if isinstance(obj, dict):
        return {str(k): clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return None if math.isnan(obj) else float(obj)  # ±inf: written as "inf" (jsonio)
    return obj


def report_document(
    *,
    state,
    problem,
    tuned: Controller,
    holdout: dict,
    holdout_rows: list[dict],
    variations: Sequence[Variation],
    stability: dict,
    seconds: dict,
) -> dict:
    """The report as plain data (``<controller>-report.json``)."""
    s = problem.settings
    space = problem.space
    paper_vals = space.of(problem.paper)
    tuned_vals = space.of(tuned)
    start_vals = (state.start or {}).get("values", paper_vals)
    return clean({
        "tool": "ehakit tune",
        "version": __version__,
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "controller": s.controller,
        "rig": {"name": problem.rig.name, "description": problem.rig.description},
        "settings": s.to_dict(),
        "objective": {"definition": OBJECTIVE_TEXT, **s.weights.to_dict(),
                      "paper_J": score({x.name: {"Me": 1.0, "mu": 1.0, "tv": 1.0}
                                        for x in problem.tune_scenarios}, s.weights),
                      "yardstick": "esmobc (paper gains)", "tuning_refs": state.refs},
        "tuning_scenarios": [{"name": x.name, "duration": x.duration,
                              "eval_window": x.eval_window} for x in problem.tune_scenarios],
        "holdout_scenarios": [{"name": x.name, "duration": x.duration,
                               "eval_window": x.eval_window} for x in problem.scenarios],
        "tuning_variations": [v.to_dict() for v in problem.variations],
        "holdout_variations": [v.to_dict() for v in variations],
        "space": [{**g.to_dict(), "paper": paper_vals[g.key], "start": start_vals[g.key],
                   "tuned": tuned_vals[g.key]} for g in space.gains],
        "search": {
            "evaluations": state.evaluations,
            "generations": state.generation,
            "simulated_runs": state.simulated_runs,
            "start_J": (state.start or {}).get("J"),
            "start_status": (state.start or {}).get("status"),
            "best_J": (state.best or {}).get("J"),
            "stopped": state.stopped,
            "history": state.history,
            "search_seconds": state.elapsed,
        },
        "tuned": tuned.to_dict(),
        "paper": problem.paper.to_dict(),
        "holdout": holdout,
        "holdout_runs": holdout_rows,
        "stability": stability,
        "seconds": seconds,
    })  # fmt: skip


def _f(v, spec: str = ".4g") -> str:
    return number(v, spec)


def report(doc: dict) -> Document:
    """``<controller>-report`` as a :class:`~ehakit.render.Document`, from
    :func:`report_document`'s output."""
    c = doc["controller"]
    s = doc["settings"]
    srch = doc["search"]
    h = doc["holdout"]
    out = Document(f"Tuned {c} vs the paper's gains on {doc['rig']['name']}")
    out.paragraph(
        f"ehakit {doc['version']}, {doc['created']}; seed {s['seed']}; "
        f"{srch['evaluations']} candidates in {srch['generations']} generations "
        f"({srch['simulated_runs']} simulated runs, {srch['search_seconds']:.0f} s of search)"
        + (f"; CMA-ES stopped early: {srch['stopped']}" if srch["stopped"] else "")
        + "."
    )
    out.paragraph(
        f"**Objective.** {doc['objective']['definition']}; "
        f"w = {doc['objective']['hinge_weight']:g}, g_me = {doc['objective']['me_goal']:g}, "
        f"g_mu = {doc['objective']['mu_goal']:g}, g_tv = {doc['objective']['tv_goal']:g} "
        f"(the paper ESMOBC scores {_f(doc['objective']['paper_J'])}). "
        "Tuning set: the nominal rig and "
        f"{s['n_variations'] - 1} variations (±{100 * s['spread']:g} % on plant.beta, Ct, Ba,"
        " Af, Ja and the load mass), scenarios "
        + ", ".join(f"{x['name']} {x['duration']:g} s (last {x['eval_window']:g} s scored)"
                    for x in doc["tuning_scenarios"])
        + ". Start J = " + _f(srch["start_J"]) + f" ({srch['start_status']}), best J = "
        + _f(srch["best_J"]) + "."
    )  # fmt: skip
    out.paragraph(
        "**Stability constraint.** Rejected before simulation if the boundary-layer ESMO "
        f"is unstable at L/{s['rules']['L_margin']:g} or its update at "
        f"{s['rules']['ts_margin']:g} Ts, or if the linearised loop at "
        f"{s['rules']['ts_margin']:g} Ts is unstable at a sliding point where the paper's "
        "gains are stable (ehakit.analysis); rejected after simulation if any "
        f"run diverges or a run at {s['rules']['ts_margin']:g} Ts on "
        f"{s['rules']['margin_scenario']} is not bounded (Me > {s['rules']['me_factor']:g}x, "
        "or on the pump limit)."
    )
    out.heading("Settings")
    settings = Table(["setting", "unit", "bounds", "paper", "tuned", "tuned/paper"])
    for g in doc["space"]:
        settings.add(g["key"], g["unit"], f"{g['lo']:.4g} .. {g['hi']:.4g}", f"{g['paper']:.5g}",
                     f"{g['tuned']:.5g}", _f(_ratio(g["tuned"], g["paper"]), ".3g"))  # fmt: skip
    out.table(settings)
    nv = len(doc["holdout_variations"]) - 1
    out.heading(f"Held-out comparison ({nv} variations never used in tuning, full scenarios)")
    out.paragraph(
        "Means (and worst) over the held-out variations; 'nominal' is the rig itself with a "
        "held-out noise seed. Ratio = tuned mean / paper mean."
    )
    for name, e in h["per_scenario"].items():
        out.heading(name, level=3)
        table = Table(["index", "paper mean (worst)", "tuned mean (worst)", "ratio",
                       "paper nominal", "tuned nominal"])  # fmt: skip
        for k in SHOWN:
            p, t = e["paper"]["variations"][k], e["tuned"]["variations"][k]
            pn = (e["paper"]["nominal"] or {}).get(k)
            tn = (e["tuned"]["nominal"] or {}).get(k)
            table.add(LABELS[k], f"{_f(p['mean'])} ({_f(p['max'])})",
                      f"{_f(t['mean'])} ({_f(t['max'])})", _f(e["ratios"][k], ".3f"), _f(pn),
                      _f(tn))  # fmt: skip
        out.table(table)
        tg = e["target"]
        out.paragraph(
            f"Target in {name}: Me halved {'yes' if tg['Me_halved'] else 'NO'}, mu_e no worse "
            f"{'yes' if tg['mu_no_worse'] else 'NO'}, TV(u) no worse "
            f"{'yes' if tg['tv_no_worse'] else 'NO'}, diverged tuned runs "
            f"{e['tuned']['variations']['diverged']}; paired share of variations with Me "
            f"halved {_f(tg['paired_Me_halved_share'], '.0%')}."
        )
    out.paragraph(
        f"**Target (every scenario): {'MET' if h['target_met'] else 'NOT MET'}.** "
        f"Held-out J: tuned {_f(h['J'].get('tuned'))}, paper {_f(h['J'].get('paper'))}"
        + (f", paper ESMOBC {_f(h['J'].get('yardstick'))}" if "yardstick" in h["J"] else "")
        + "."
    )
    out.heading("Stability")
    ob = doc["stability"]["observer"]
    if ob["paper"] is None or ob["tuned"] is None:
        out.paragraph("The controller's observer is not the ESMO: no ESMO margins apply.")
    else:
        esmo = Table(["ESMO", "omega [rad/s]", "L = eta/eps [1/s]", "smallest stable L [1/s]",
                      "largest stable Ts of its update [ms]"])  # fmt: skip
        for lab in ("paper", "tuned"):
            o = ob[lab]
            esmo.add(lab, f"{o['omega']:.4g}", f"{o['L']:.4g}", _f(o["L_min"]),
                     f"{o['ts_max'] * 1e3:.4g}")  # fmt: skip
        out.table(esmo)
    st = doc["stability"]
    lr, lm, k = st["loop_radius"], st["loop_radius_margin"], st["ts_margin"]
    out.paragraph(
        f"Linearised sampled loop (ehakit.analysis), spectral radius at sliding points at Ts "
        f"and at {k:g} Ts. The constraint: at {k:g} Ts the tuned radius must be < 1 wherever "
        "the paper's is (with a time constant under "
        f"{doc['settings']['rules']['linear_tau_max']:g} s). Radii > 1, e.g. on the "
        "friction's Stribeck branch, come with small bounded limit cycles in the simulations."
    )
    loop = Table(["angle [deg]", "rate [rad/s]", "load [kg]", "paper, Ts", "tuned, Ts",
                  f"paper, {k:g} Ts", f"tuned, {k:g} Ts"])  # fmt: skip
    for i, pt in enumerate(st["loop_points"]):
        loop.add(f"{pt['angle_deg']:.1f}", f"{pt['rate']:+.3f}", f"{pt['load_mass']:g}",
                 _f(lr["paper"][i], ".5f"), _f(lr["tuned"][i], ".5f"),
                 _f(lm["paper"][i], ".5f"), _f(lm["tuned"][i], ".5f"))  # fmt: skip
    out.table(loop)
    if doc["stability"].get("loop_note"):
        out.paragraph(f"n/a: {doc['stability']['loop_note']}")
    out.paragraph(f"Wall time: search {doc['seconds']['search']:.0f} s, held-out "
                  f"{doc['seconds']['holdout']:.0f} s.")  # fmt: skip
    return out


def markdown_report(doc: dict) -> str:
    """``<controller>-report.md`` from :func:`report_document`'s output."""
    return report(doc).to_markdown()


def write_report(doc: dict, md_path: Path, json_path: Path) -> None:
    """Write both report files."""
    from ehakit.outdir import write_text

    jsonio.write_json(json_path, clean(doc), indent=1)
    write_text(md_path, markdown_report(doc))


# ----- across controllers -----------------------------------------------------------------
def summary_document(reports: Sequence[dict]) -> dict:
    """Tuned ESMOBC against the best tuned baseline (by held-out J) and the paper gains."""
    by = {r["controller"]: r for r in reports}
    keys = {json.dumps(r["holdout_variations"], sort_keys=True) for r in reports}
    rigs = {r["rig"]["name"] for r in reports}
    rows = []
    scenarios = list(next(iter(by.values()))["holdout"]["per_scenario"]) if by else []
    for c, r in by.items():
        for lab in ("paper", "tuned"):
            rows.append({
                "controller": c, "gains": lab, "J_holdout": r["holdout"]["J"].get(lab),
                **{s: {k: r["holdout"]["per_scenario"][s][lab]["variations"][k]["mean"]
                       for k in SHOWN} for s in scenarios},
                "diverged": sum(r["holdout"]["per_scenario"][s][lab]["variations"]["diverged"]
                                for s in scenarios),
            })  # fmt: skip
    base = [x for x in rows if x["controller"] != "esmobc" and x["gains"] == "tuned"]
    base = [x for x in base if x["J_holdout"] is not None]
    best = min(base, key=lambda x: x["J_holdout"]) if base else None
    esm = next((x for x in rows if x["controller"] == "esmobc" and x["gains"] == "tuned"), None)
    gap = gap_each = None
    if best and esm:
        gap = {s: {k: _ratio(esm[s][k], best[s][k]) for k in SHOWN} for s in scenarios}
        # Stricter: against the best tuned baseline in each index and scenario separately.
        gap_each = {
            s: {k: _ratio(esm[s][k], min(b[s][k] for b in base if b[s][k] is not None))
                for k in SHOWN}
            for s in scenarios
        }  # fmt: skip
    return clean({
        "comparable": len(keys) == 1 and len(rigs) == 1,
        "rig": sorted(rigs),
        "scenarios": scenarios,
        "rows": rows,
        "best_tuned_baseline": best["controller"] if best else None,
        "esmobc_target_met": by["esmobc"]["holdout"]["target_met"] if "esmobc" in by else None,
        "gap_esmobc_over_best_baseline": gap,
        "gap_esmobc_over_best_baseline_each_index": gap_each,
    })  # fmt: skip


def summary(doc: dict) -> Document:
    """``summary`` as a :class:`~ehakit.render.Document`, from :func:`summary_document`'s
    output."""
    out = Document("Tuning summary (held-out means)")
    if not doc["comparable"]:
        out.paragraph("**Warning:** the reports in this directory used different rigs or "
                      "held-out sets; the rows are not comparable.")  # fmt: skip
    out.paragraph(f"Rig: {', '.join(doc['rig'])}. J_holdout is the tuning objective with the "
                  "paper ESMOBC on the held-out set as yardstick (lower is better).")  # fmt: skip
    for s in doc["scenarios"]:
        out.heading(s, level=3)
        table = Table(["controller", "gains", *(LABELS[k] for k in SHOWN)])
        for r in doc["rows"]:
            table.add(r["controller"], r["gains"], *(_f(r[s][k]) for k in SHOWN))
        out.table(table)
    overall = Table(["controller", "gains", "J_holdout", "diverged runs"])
    for r in doc["rows"]:
        overall.add(r["controller"], r["gains"], _f(r["J_holdout"]), str(r["diverged"]))
    out.table(overall)
    if doc["esmobc_target_met"] is not None:
        out.paragraph("ESMOBC target (Me halved, mu_e and TV(u) no worse, every scenario): "
                      + ("**met**." if doc["esmobc_target_met"] else "**not met**."))  # fmt: skip
    if doc["gap_esmobc_over_best_baseline"]:
        b = doc["best_tuned_baseline"]
        out.paragraph(f"Headline: tuned ESMOBC / best tuned baseline ({b}), held-out means:")
        gap = Table(["scenario", *(LABELS[k] for k in SHOWN)])
        for s, g in doc["gap_esmobc_over_best_baseline"].items():
            gap.add(s, *(_f(g[k], ".3f") for k in SHOWN))
        out.table(gap)
        out.paragraph("Stricter: tuned ESMOBC / the best tuned baseline in each index and "
                      "scenario separately:")  # fmt: skip
        each = Table(["scenario", *(LABELS[k] for k in SHOWN)])
        for s, g in doc["gap_esmobc_over_best_baseline_each_index"].items():
            each.add(s, *(_f(g[k], ".3f") for k in SHOWN))
        out.table(each)
    return out


def summary_markdown(doc: dict) -> str:
    """``summary.md`` from :func:`summary_document`'s output."""
    return summary(doc).to_markdown()


def write_summary(out: Path) -> Path | None:
    """Rebuild ``summary.md`` / ``summary.json`` from every ``*-report.json`` in ``out``
    (derived files: rewritten whenever a controller's report changes)."""
    reports = [jsonio.read_json(p) for p in sorted(out.glob("*-report.json"))]
    if not reports:
        return None
    doc = summary_document(reports)
    jsonio.write_json(out / "summary.json", doc, indent=1)
    from ehakit.outdir import write_text

    return write_text(out / "summary.md", summary_markdown(doc))


__all__ = [
    "holdout_variations",
    "markdown_report",
    "report_document",
    "run_holdout",
    "stability_info",
    "summarize_holdout",
    "summary_document",
    "summary_markdown",
    "write_report",
    "write_summary",
]
