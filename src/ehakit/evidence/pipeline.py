"""``ehakit calibrate`` end to end: three posteriors, their comparison, the ensembles.

    from ehakit.evidence.pipeline import calibrate
    doc = calibrate("calib", budget="quick", seed=1)
    print("\\n".join(doc["analysis"]["summary"]))

Writes into OUT (the output-folder rule of :mod:`ehakit.outdir`):

- ``chains/EVIDENCE/`` for ``tables``, ``text`` and ``both``: the SMC run's evaluation
  cache (Parquet chunks, written as it goes), ``settings.json`` and, once finished,
  ``state.json`` (:mod:`ehakit.evidence.sampler`; ``--resume`` replays and continues);
- ``summary.json``: prior, terms, diagnostics, the comparison of the posteriors
  (:func:`ehakit.evidence.report.analyse`) and ESMOBC's held-out prediction;
- ``report.md`` and ``corner.png``;
- ``ensembles/paper-evidence.parquet`` (joint), ``paper-tables.parquet``,
  ``paper-text.parquet``: the ensembles ``ehakit reproduce`` reads;
- ``presets/paper-evidence.toml`` ...: each posterior's best sample as a rig preset.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from ehakit import jsonio
from ehakit.evidence.ensemble import Ensemble, save_ensemble
from ehakit.evidence.likelihood import EVIDENCE, Likelihood
from ehakit.evidence.prior import Prior
from ehakit.evidence.report import (
    WORDS,
    Posterior,
    analyse,
    corner_plot,
    ensemble_of,
    preset_toml,
)
from ehakit.evidence.sampler import BUDGETS, Budget, load_run, sample
from ehakit.scenario import Scenario, load_scenario

#: What ``ehakit calibrate`` writes into OUT.
CALIBRATE_OUTPUTS = ("chains", "summary.json", "report.md", "corner.png", "ensembles", "presets")
#: File name of each evidence's ensemble and preset.
NAMES = {"both": "paper-evidence", "tables": "paper-tables", "text": "paper-text"}
SCENARIOS = ("slow-light", "slow-heavy", "fast-light")
INDEXES = {"Me": "Me_deg", "mu": "mu_deg", "sigma": "sigma_deg"}


def predict_esmobc(
    ensemble: Ensemble,
    scenarios: Mapping[str, Scenario] | None = None,
    workers: int | None = None,
) -> list[dict]:
    """ESMOBC's nine cells over ``ensemble`` (never fitted): per cell the paper's value,
    the 5/50/95 % quantiles over the members, and the share of members below the paper."""
    from ehakit.control import make_controller
    from ehakit.sim.batch import RunSpec, simulate_batch

    scen = {n: (scenarios or {}).get(n) or load_scenario(n) for n in SCENARIOS}
    rigs = ensemble.rigs()
    ctrl = make_controller("esmobc")
    runs = [RunSpec(ctrl, scen[n], rig) for rig in rigs for n in SCENARIOS]
    table = simulate_batch(runs, workers=workers).table
    w = ensemble.weights
    out = []
    for k, name in enumerate(SCENARIOS):
        rows = table.iloc[k :: len(SCENARIOS)]
        paper = scen[name].paper.get("esmobc", {})
        for index, column in INDEXES.items():
            v = rows[column].to_numpy(dtype=float)
            ok = np.isfinite(v)
            q = _weighted_quantiles(v[ok], w[ok], (0.05, 0.5, 0.95)) if ok.any() else [math.nan] * 3
            p = float(paper.get(index, math.nan))
            below = float(np.sum(w[ok] * (v[ok] < p)) / np.sum(w[ok])) if ok.any() else math.nan
            out.append(
                {
                    "scenario": name,
                    "index": index,
                    "paper": p,
                    "q05": q[0],
                    "q50": q[1],
                    "q95": q[2],
                    "members_below_paper": below,
                    "inside": bool(q[0] <= p <= q[2]),
                    "diverged": int((~ok).sum()),
                    "at_limit_median": float(np.nanmedian(rows["sat_frac"])),
                }
            )
    return out


def _weighted_quantiles(v: np.ndarray, w: np.ndarray, qs: Sequence[float]) -> list[float]:
    order = np.argsort(v)
    v, w = v[order], w[order]
    c = (np.cumsum(w) - 0.5 * w) / w.sum()
    return [float(np.interp(q, c, v)) for q in qs]


def calibrate(
    out: str | Path,
    *,
    budget: str | Budget = "standard",
    seed: int = 1,
    evidence: Sequence[str] = EVIDENCE,
    resume: bool = False,
    force: bool = False,
    workers: int | None = None,
    params: Sequence[str] | None = None,
    progress: Callable[[dict], None] | None = None,
    command: str = "",
    likelihoods: Mapping[str, Likelihood] | None = None,
    scenarios: Mapping[str, Scenario] | None = None,
) -> dict:
    """Sample each evidence's posterior into ``out``, compare them, write the ensembles.

    ``likelihoods`` (tests) replaces the default :class:`Likelihood` of an evidence
    (other cells, terms or short scenarios); ``scenarios`` then serves the ESMOBC
    prediction. Returns summary.json's content.
    """
    from ehakit.outdir import output_folder, write_text

    if resume and force:
        raise ValueError("--resume and --force exclude each other")
    out = Path(out)
    the_budget = BUDGETS[budget] if isinstance(budget, str) else budget
    prior = Prior.subset(params) if params else Prior()
    command = command or f"ehakit calibrate --out {out} --budget {the_budget.name} --seed {seed}"
    with output_folder(out, "calibrate", force=force, resume=resume,
                       planned=CALIBRATE_OUTPUTS, can_resume=True) as folder:  # fmt: skip
        posteriors: dict[str, Posterior] = {}
        states = {}
        for name in evidence:
            lk = (likelihoods or {}).get(name) or Likelihood(prior, name, workers=workers)
            folder.path(f"chains/{name}/{'.keep'}")
            states[name] = sample(out / "chains" / name, lk, the_budget, seed=seed,
                                  resume=resume, progress=progress)  # fmt: skip
            run = load_run(out / "chains" / name)
            posteriors[name] = Posterior.from_run(name, lk.prior, run)
            lk_terms = lk.terms
        result = analyse(posteriors, lk_terms)
        diagnostics = {
            name: {
                **posteriors[name].diagnostics,
                "evaluations": int(states[name]["evaluations"]),
                "evaluations_replayed": int(states[name]["evaluations_replayed"]),
                "runs_simulated": int(states[name]["runs"]),
                "wall_time_s": round(float(states[name]["wall_time_s"]), 1),
                "load_average": _load_range(states[name].get("load", [])),
                "budget": the_budget.name,
                "seed": seed,
            }
            for name in posteriors
        }
        doc = {
            "command": command,
            "budget": the_budget.name,
            "seed": seed,
            "prior": prior.to_list(),
            "terms": [t.to_dict() for t in lk_terms],
            "analysis": result,
            "diagnostics": diagnostics,
            "ensembles": {},
            "prediction": {},
        }
        for name, post in posteriors.items():
            provenance = {
                "summary": result["summary"],
                "diagnostics": diagnostics[name],
                "sampler_command": command,
                "evidence": name,
                "tables_J95": result["tables_J95"],
                "satisfies": {
                    k: result["posteriors"][name][k]
                    for k in ("satisfies_text", "satisfies_tables", "satisfies_both")
                },
            }
            ens = ensemble_of(post, jsonio.to_data(provenance))
            path = folder.path(f"ensembles/{NAMES.get(name, name)}.parquet")
            save_ensemble(ens, path)
            doc["ensembles"][name] = str(path.relative_to(out))
            best = ens.members[0]
            preset = preset_toml(
                best,
                NAMES.get(name, name),
                f"The particle of highest posterior density under {WORDS[name]} in the "
                f"final SMC cloud (ehakit calibrate --budget {the_budget.name} --seed "
                f"{seed}); docs/evidence.md.",
                {
                    "evidence": name,
                    "rule": "the particle of highest posterior density (log-likelihood; "
                    "the prior is uniform) in the final SMC cloud",
                    "log_posterior": best.log_posterior,
                    "ensemble": f"{NAMES.get(name, name)}.parquet",
                    "command": command,
                    "satisfies_text": result["posteriors"][name]["best"]["satisfies_text"],
                    "J": result["posteriors"][name]["best"]["J"],
                },
            )
            write_text(folder.path(f"presets/{NAMES.get(name, name)}.toml"), preset)
            doc["prediction"][name] = predict_esmobc(ens, scenarios, workers)
        corner_plot(posteriors, folder.path("corner.png"))
        write_text(folder.path("summary.json"), jsonio.dumps(doc, indent=1))
        write_text(folder.path("report.md"), report_markdown(doc))
    return doc


def _load_range(values: Sequence[float]) -> str:
    if not values:
        return f"{os.getloadavg()[0]:.2f}"
    return f"{min(values):.2f}-{max(values):.2f}"


def report_markdown(doc: Mapping) -> str:
    """The report page: summary, diagnostics, per-term pass rates, intervals, prediction
    (content here; the format is :mod:`ehakit.render`'s)."""
    from ehakit.render import Document, Table, number

    a = doc["analysis"]
    out = Document("Posterior calibration against the paper's evidence")
    out.paragraph(
        f"`{doc['command']}` (budget {doc['budget']}, seed {doc['seed']}; "
        f"{time.strftime('%Y-%m-%d %H:%M')}). Definitions: docs/evidence.md."
    )
    out.heading("What the evidence allows").bullets(list(a["summary"]))
    out.heading("Diagnostics")
    align = ["left", *["right"] * 6, "left", *["right"] * 3]
    diagnostics = Table(
        ["evidence", "log Z", "particles", "stages", "evaluations", "runs", "wall", "load",
         "ESS min", "moved min", "distinct"],
        align=align,
    )  # fmt: skip
    for name, d in doc["diagnostics"].items():
        diagnostics.add(
            name, number(d["log_evidence"], ".2f"), str(d["particles"]), str(d["stages"]),
            str(d["evaluations"]), str(d["runs_simulated"]), f"{d['wall_time_s']:.0f} s",
            str(d["load_average"]), number(d["ess_min"], ".2f"), number(d["moved_min"], ".2f"),
            str(d["distinct_final"]),
        )  # fmt: skip
    out.table(diagnostics)
    if "log_R" in a:
        out.paragraph(
            f"log R = log Z_both - log Z_tables - log Z_text = {number(a['log_R'], '.2f')} nats."
        )
    out.paragraph(
        "Tempering schedule (exponent φ per stage; ESS of the reweighted cloud as a share "
        "of the particles; share of particles the Metropolis steps moved):"
    )
    out.bullets([
        f"{name}: " + ", ".join(
            f"φ {p:.3g} (ESS {e:.2f}, moved {m:.2f})"
            for p, e, m in zip(d["phi"], d["ess"], d["moved"], strict=True)
        )
        for name, d in doc["diagnostics"].items()
    ])  # fmt: skip
    out.heading("Each qualitative term: share of each posterior that passes it")
    posteriors = a["posteriors"]
    terms = Table(
        ["term", *posteriors, "statement"], align=["left", *["right"] * len(posteriors), "left"]
    )
    for t in doc["terms"]:
        rates = [f"{100 * p['term_pass_rate'][t['name']]:.0f} %" for p in posteriors.values()]
        terms.add(t["name"], *rates, f'{t["source"]}: "{t["quote"][:80]}..."')
    out.table(terms)
    out.heading("Parameters: median and 90 % interval")
    names = list(posteriors)
    intervals = Table(
        ["parameter", *names, "overlap tables/text"],
        align=["left", *["left"] * len(names), "right"],
    )
    for p in doc["prior"]:
        if p["key"] not in posteriors[names[0]]["intervals"]:
            continue
        cells = []
        for n in names:
            lo, mid, hi = posteriors[n]["intervals"][p["key"]]
            cells.append(f"{mid:.3g} [{lo:.3g}, {hi:.3g}]")
        ov = a["overlap_tables_text"].get(p["key"], math.nan)
        intervals.add(p["key"], *cells, number(ov, ".2f", "nan"))
    out.table(intervals)
    out.paragraph("Gain readings (posterior probability):")
    out.bullets([
        f"{n}, {ctrl}: " + ", ".join(f"{k} {100 * v:.0f} %" for k, v in shares.items())
        for n in names
        for ctrl, shares in posteriors[n]["readings"].items()
    ])  # fmt: skip
    out.heading("ESMOBC, held out: predicted 5-95 % band against the paper")
    for n, rows in doc["prediction"].items():
        out.paragraph(f"**{n}** ensemble:")
        band = Table(
            ["scenario", "index", "paper", "5 %", "50 %", "95 %", "inside", "members below paper"],
            align=["left", "left", "right", "right", "right", "right", "left", "right"],
        )
        for r in rows:
            band.add(
                r["scenario"], r["index"], number(r["paper"], ".3f"), number(r["q05"], ".3f"),
                number(r["q50"], ".3f"), number(r["q95"], ".3f"), "yes" if r["inside"] else "no",
                f"{100 * r['members_below_paper']:.0f} %",
            )  # fmt: skip
        out.table(band)
    out.paragraph("![corner plot](corner.png)")
    return out.to_markdown()


__all__ = ["CALIBRATE_OUTPUTS", "NAMES", "calibrate", "predict_esmobc", "report_markdown"]
