"""What ``identify`` writes: identified.toml, identification.json, figures, report.md.

Files go into one output directory under the output-folder rule of :mod:`ehakit.outdir`
(the command records them in its manifest, so ``--force`` never replaces a user's file).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from ehakit.ident.pipeline import Identification, pressure_scores
from ehakit.jsonio import write_json
from ehakit.outdir import atomic_path, write_text
from ehakit.params.rig import SECTIONS
from ehakit.render import Cell, Document, Table, number, save_png

FILES = (
    "identified.toml",
    "identification.json",
    "report.md",
    "fit.png",
    "residuals.png",
    "correlations.png",
    "holdout.png",
)


def _toml_number(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    return repr(float(value))


def rig_toml(ident: Identification) -> str:
    """The identified rig with every field of every section written out."""
    rig = ident.rig
    fitted = {r.name: r for r in ident.params}
    lines = [
        "# Rig identified by ehakit identify. Every section is written in full, so this",
        "# file does not depend on any preset's defaults. Use it with --rig FILE.",
        f'name = "{rig.name}"',
        "description = " + json.dumps(rig.description),
        'provenance = "ehakit identify"',
    ]
    if not ident.adequacy.adequate:
        lines.insert(2, "# WARNING: " + ident.adequacy.message())
    for section in SECTIONS:
        lines += ["", f"[{section}]"]
        for f in dataclasses.fields(getattr(rig, section)):
            value = getattr(getattr(rig, section), f.name)
            if f.metadata.get("integer"):
                value = int(value)
            note = ""
            if section == "plant" and f.name in fitted:
                r = fitted[f.name]
                if r.identifiable:
                    note = (
                        f"  # identified, 95 % CI [{r.ci95[0]:.4g}, {r.ci95[1]:.4g}], robust "
                        f"[{r.ci95_robust[0]:.4g}, {r.ci95_robust[1]:.4g}] {r.unit}"
                    )
                else:
                    note = f"  # NOT identifiable from the log ({r.reason}): base value kept"
            lines.append(f"{f.name} = {_toml_number(value)}{note}")
    for r in ident.params:
        if r.where != "plant":
            lines.append(
                f"# {r.name} of the log (not a rig value): {r.value:.4g} {r.unit}"
                + ("" if r.identifiable else " (not identifiable: the log's default)")
            )
    return "\n".join(lines) + "\n"


def _finite(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def identification_json(ident: Identification) -> dict:
    """parameters (value used, noise-only and robust 95 % intervals, identifiable, why),
    fit, holdout, correlations (stage 1, all parameters), the adequacy check, the
    determined combinations of undetermined parameters, and whether to trust it."""
    params = {
        r.name: {
            "value": r.value,
            "ci95": [_finite(r.ci95[0]), _finite(r.ci95[1])],
            "ci95_robust": [_finite(r.ci95_robust[0]), _finite(r.ci95_robust[1])],
            "identifiable": r.identifiable,
            "unit": r.unit,
            "estimate": _finite(r.estimate),
            "base": r.base,
            "reason": r.reason,
            "of": "log" if r.where != "plant" else "rig",
        }
        for r in ident.params
    }
    held = ident.holdout
    return {
        "parameters": params,
        "fit": {k: _finite(v) for k, v in ident.fit.items()},
        "holdout": {k: _finite(v) for k, v in held.items()} if held else None,
        "correlations": [
            [round(float(c), 6) for c in row] for row in ident.uncertainty.correlations
        ],
        "adequacy": ident.adequacy.to_json(),
        "combinations": [_combination(c) for c in ident.combinations],
        "trustworthy": ident.trustworthy,
    }


def _ci95_factor(c: dict) -> float:
    """The ×/÷ factor of a combination's 95 % interval."""
    return math.exp(1.959963984540054 * c["sigma_ln"])


def _combination(c: dict) -> dict:
    return {
        "exponents": c["weights"],
        "value": c["value"],
        "base": c["base"],
        "ci95_factor": _ci95_factor(c),
    }


def combination_text(c: dict) -> str:
    """``Ct^1 · Dp^-0.98`` for a combination's exponents."""
    return " · ".join(f"{n}^{w:g}" for n, w in c["weights"].items())


def write_all(ident: Identification, out: Path) -> list[Path]:
    """Write every file; returns their paths."""
    written = []
    write_text(out / "identified.toml", rig_toml(ident))
    written.append(out / "identified.toml")
    doc = identification_json(ident)
    write_json(out / "identification.json", doc)
    written.append(out / "identification.json")
    written += write_figures(ident, out)
    write_text(out / "report.md", markdown(ident, [p.name for p in written]))
    written.append(out / "report.md")
    return written


def _traces(prob, st):
    """Per log: (source, t, measured (n,3), simulated (n,3), mask (n,3))."""
    out, offset = [], 0
    for log in prob.logs:
        sl = slice(offset, offset + log.n)
        out.append((log.source, log.t, prob.meas[sl], st.out[sl], prob.mask[sl]))
        offset += log.n
    return out


def _save(fig, path: Path) -> Path:
    """One figure to ``path``, recorded by the output folder (closed after saving)."""
    with atomic_path(path) as tmp:
        save_png(fig, tmp)
    return path


def write_figures(ident: Identification, out: Path) -> list[Path]:
    """fit.png, residuals.png, correlations.png (and holdout.png with hold-out logs)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    sets = [("fit.png", ident.problem, ident.state, "identification log")]
    if ident.holdout_problem is not None:
        sets.append(("holdout.png", ident.holdout_problem, ident.holdout_state, "hold-out log"))
    for name, prob, st, label in sets:
        traces = _traces(prob, st)
        rows = 2 if prob.mask[:, 1].any() else 1
        fig, axes = plt.subplots(
            rows, len(traces), figsize=(7 * len(traces), 3 * rows), squeeze=False
        )
        for j, (src, t, meas, sim, mask) in enumerate(traces):
            ax = axes[0, j]
            ax.plot(t, np.degrees(meas[:, 0]), "k", lw=0.8, label="measured")
            ax.plot(t, np.degrees(sim[:, 0]), "C1", lw=0.8, label="simulated (segments)")
            ax.set_ylabel("angle [deg]")
            ax.set_title(f"{label}: {Path(src).name}", fontsize=9)
            ax.legend(loc="best", fontsize=8)
            if rows == 2:
                ax = axes[1, j]
                if mask[:, 1].any():
                    for c, col in ((1, "C0"), (2, "C2")):
                        ax.plot(t, meas[:, c] / 1e6, col, lw=0.6, alpha=0.6, label=f"p{c} meas")
                        ax.plot(t, sim[:, c] / 1e6, "k--" if c == 1 else "k:", lw=0.7,
                                label=f"p{c} sim")  # fmt: skip
                    ax.legend(loc="best", fontsize=7, ncol=2)
                ax.set_ylabel("pressure [MPa abs]")
            axes[-1, j].set_xlabel("time [s]")
        fig.tight_layout()
        paths.append(_save(fig, out / name))

    traces = _traces(ident.problem, ident.state)
    chans = [c for c in range(3) if ident.problem.mask[:, c].any()]
    fig, axes = plt.subplots(len(chans), 1, figsize=(8, 2.4 * len(chans)), squeeze=False)
    for i, c in enumerate(chans):
        ax = axes[i, 0]
        for src, t, meas, sim, _ in traces:
            scale = math.degrees(1.0) if c == 0 else 1e-3
            ax.plot(t, (sim[:, c] - meas[:, c]) * scale, lw=0.5, label=Path(src).name)
        ax.set_ylabel(["angle [deg]", "p1 [kPa]", "p2 [kPa]"][c])
        ax.axhline(0.0, color="k", lw=0.5)
    axes[0, 0].set_title("residuals: simulated - measured")
    axes[-1, 0].set_xlabel("time [s]")
    fig.tight_layout()
    paths.append(_save(fig, out / "residuals.png"))

    unc = ident.uncertainty
    n = len(unc.names)
    fig, ax = plt.subplots(figsize=(1.0 + 0.6 * n, 0.8 + 0.55 * n))
    im = ax.imshow(unc.correlations, vmin=-1, vmax=1, cmap="RdBu_r")
    ax.set_xticks(range(n), unc.names, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(n), unc.names, fontsize=8)
    for i in range(n):
        for j in range(n):
            ax.text(j, i, f"{unc.correlations[i, j]:.2f}", ha="center", va="center", fontsize=6)
    fig.colorbar(im, ax=ax, shrink=0.8)
    ax.set_title("parameter correlations (ln values)", fontsize=9)
    fig.tight_layout()
    paths.append(_save(fig, out / "correlations.png"))
    return paths


def interval_text(ci: tuple[float, float], spec: str = ".5g") -> str:
    """``[lo, hi]`` of an interval, each end formatted with ``spec``."""
    return f"[{number(ci[0], spec)}, {number(ci[1], spec)}]"


def document(ident: Identification, figures: list[str]) -> Document:
    """report.md as a :class:`~ehakit.render.Document`: the parameters, the fit, what the
    log could not determine, whether the model explains the log, and the figures (file
    names in the report's folder; only the ``.png`` ones are shown)."""
    prob = ident.problem
    adq, unc, fit = ident.adequacy, ident.uncertainty, ident.fit
    segment_s = prob.segment_samples * prob.sample_time
    doc = Document("Identification report")
    if not adq.adequate:
        doc.paragraph(f"**Warning: {adq.message()}.**")
    doc.paragraph(
        f"Logs: {', '.join(f'`{log.source}`' for log in prob.logs)} "
        f"({sum(log.duration for log in prob.logs):.1f} s at Ts = {prob.sample_time:g} s, "
        f"pressures {'measured' if prob.mask[:, 1].any() else 'not measured'}). "
        f"Multiple shooting over {prob.n_segments} segments of {segment_s:g} s; "
        f"{ident.iterations} iterations, {ident.evaluations:.0f} replays of the logs, "
        f"{ident.seconds:.1f} s."
    )
    params = Table(
        ["parameter", "value used", "95 % interval (noise)", "95 % interval (robust)",
         "identifiable", "estimate", "base", "unit"],
        align=["left", "right", "left", "left", "left", "right", "right", "left"],
    )  # fmt: skip
    for r in ident.params:
        params.add(
            r.name, number(r.value, ".5g"), interval_text(r.ci95),
            interval_text(r.ci95_robust), "yes" if r.identifiable else Cell("no", strong=True),
            number(r.estimate), number(r.base), r.unit,
        )  # fmt: skip
    doc.table(params)

    doc.heading("Fit")
    pressures = pressure_scores(prob, ident.state)
    said = [
        f"Identification logs: angle RMSE {fit['rmse_deg']:.4f} deg, fit "
        f"{fit['fit_percent']:.2f} %"
        + "".join(f", {k} fit {v:.2f} %" for k, v in pressures.items())
        + "."
    ]
    if ident.holdout:
        h = ident.holdout
        said.append(
            f"Hold-out logs (identified rig, segment states fitted, parameters held): angle "
            f"RMSE {h['rmse_deg']:.4f} deg, fit {h['fit_percent']:.2f} %."
        )
    said.append(
        "The fit percent is 100·(1 − ‖y − ŷ‖/‖y − mean y‖) over all samples; ŷ is the "
        f"replay of each {segment_s:g}-s segment from its fitted initial state, not one free run."
    )
    doc.paragraph(" ".join(said))

    doc.heading("What the log could not determine")
    missing = [r for r in ident.params if not r.identifiable]
    if not missing:
        doc.paragraph("Every requested parameter is determined to within ±20 % (95 %).")
    doc.bullets([
        f"**{r.name}**: {r.reason}. The identified rig keeps the base value {r.base:.4g} "
        f"{r.unit}; stage 1 ended at {r.estimate:.4g}."
        for r in missing
    ])  # fmt: skip
    if ident.combinations:
        doc.paragraph("Combinations of those the log does determine (95 %):")
        doc.bullets([
            f"{combination_text(c)} = {c['value']:.4g} ×/÷ {_ci95_factor(c):.3g} "
            f"(the base rig's: {c['base']:.4g}); fix all but one of them from data sheets to "
            "determine it"
            for c in ident.combinations
        ])  # fmt: skip
    if unc.flat_directions:
        doc.paragraph("Flat directions of the information (combinations of ln values the log "
                      "hardly constrains):")  # fmt: skip
        doc.bullets([
            " ".join(f"{w:+.2f}·ln {n}" for n, w in d["weights"].items())
            + f" (σ ≈ {d['sigma_ln']:.3g} in ln units)"
            for d in unc.flat_directions[:6]
        ])  # fmt: skip

    doc.heading("Does the model explain the log?")
    doc.paragraph(adq.message()[0].upper() + adq.message()[1:] + ".")
    channels = Table(
        ["channel", "residual RMS / sensor noise", "10-sample mean / white noise's", "samples"],
        align=["left", "right", "right", "right"],
    )
    for name, c in adq.channels.items():
        smooth = "n/a (quantised)" if c["smooth"] is None else number(c["smooth"], ".3g")
        channels.add(name, number(c["level"], ".3g"), smooth, str(c["samples"]))
    doc.table(channels)
    if adq.signature:
        doc.paragraph(
            "Correlation of the angle residual with: "
            + ", ".join(f"{n} {rho:+.2f}" for n, rho in adq.signature)
            + f"; correlated over {adq.correlation_ms:.3g} ms."
        )
    doc.paragraph(
        f"Intervals: noise-only, the Gauss-Newton covariance with the segment states "
        f"eliminated, residual variance factor {unc.s2:.3g}, times the residuals' "
        f"autocorrelation time {unc.tau:.3g} samples; robust, the sandwich covariance "
        "from the segments' scores (what each segment pulls). A parameter is identifiable "
        "when the wider is within ×/÷1.2."
    )

    doc.heading("Figures")
    for f in figures:
        if f.endswith(".png"):
            doc.figure(f, f)
    return doc


def markdown(ident: Identification, figures: list[str]) -> str:
    """report.md: :func:`document` as Markdown."""
    return document(ident, figures).to_markdown()
