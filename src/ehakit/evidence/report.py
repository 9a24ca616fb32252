"""What the posteriors say: agreement with each kind of evidence, the conflict, ensembles.

Definitions (docs/evidence.md):

- A rig **satisfies the text** if every qualitative term passes (its statistic on the
  stated side of its threshold).
- A rig **satisfies the tables** if its baseline misfit ``J = Σ ln(sim/paper)²`` is no
  worse than the 95th percentile of J over the tables-only posterior: it fits the 27 cells
  as well as the rigs the tables themselves allow.
- A parameter **carries the conflict** if the tables-only and text-only marginals overlap
  by less than :data:`CONFLICT_OVERLAP` (histogram overlap on the prior's cube, ten bins, or
  the discrete values; 1 = identical, 0 = disjoint).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ehakit.evidence.ensemble import READING, Ensemble, Member
from ehakit.evidence.prior import BASE, Choice, Prior
from ehakit.evidence.sampler import Run, diagnostics
from ehakit.evidence.terms import TERMS, Term

#: Marginal overlap below which a parameter carries the conflict.
CONFLICT_OVERLAP = 0.3
#: Quantile of the tables posterior's J that still "satisfies the tables".
TABLES_QUANTILE = 0.95
#: log R below minus this many nats (a Bayes factor of e^3 ≈ 20 against one rig for
#: both: "strong" on Jeffreys' scale) reads as a tension between the two evidences.
LOG_R_CONFLICT = 3.0
#: Members of a shipped ensemble.
MEMBERS = 32
#: The evidence names as sentences.
WORDS = {"tables": "the baseline cells alone", "text": "the qualitative terms alone",
         "both": "the cells and the terms together"}  # fmt: skip


@dataclass(frozen=True)
class Posterior:
    """The final particles of one SMC run (equally weighted, duplicates included), with
    their blobs (column-named) and the run's log evidence. ``log_post`` is the
    log-likelihood under the evidence (the prior is uniform on the cube)."""

    evidence: str
    prior: Prior
    z: np.ndarray
    log_post: np.ndarray
    blobs: np.ndarray
    blob_names: tuple[str, ...]
    diagnostics: dict
    log_evidence: float = math.nan

    @classmethod
    def from_run(cls, evidence: str, prior: Prior, run: Run) -> Posterior:
        return cls(evidence, prior, run.z, run.log_like, run.blobs, run.blob_names,
                   diagnostics(run), run.log_evidence)  # fmt: skip

    def __len__(self) -> int:
        return len(self.log_post)

    def column(self, name: str) -> np.ndarray:
        return self.blobs[:, self.blob_names.index(name)]

    def text_passes(self, terms: Sequence[Term] = TERMS) -> np.ndarray:
        """Per sample, does every term pass; shape (n,)."""
        ok = np.ones(len(self), dtype=bool)
        for t in terms:
            ok &= self.term_passes(t)
        return ok

    def term_passes(self, term: Term) -> np.ndarray:
        return np.array([term.passes(v) for v in self.column(f"term/{term.name}")])

    def values(self, key: str) -> np.ndarray:
        """Physical values of parameter ``key`` (a reading's index for a reading)."""
        d = self.prior.keys.index(key)
        p = self.prior.parameters[d]
        if isinstance(p, Choice):
            n = len(p.values)
            return np.minimum(np.floor(self.z[:, d] * n), n - 1)
        return np.array([p.from_unit(v) for v in self.z[:, d]])

    def best(self) -> int:
        """Index of the particle of highest log posterior (log-likelihood: the prior is
        uniform on the cube)."""
        return int(np.argmax(self.log_post))


def marginal_overlap(a: Posterior, b: Posterior, key: str) -> float:
    """Overlap of the two posteriors' marginals of ``key`` on the cube (module docstring)."""
    d = a.prior.keys.index(key)
    p = a.prior.parameters[d]
    bins = len(p.values) if isinstance(p, Choice) else 10
    ha, _ = np.histogram(np.clip(a.z[:, d], 0, 1 - 1e-12), bins=bins, range=(0, 1))
    hb, _ = np.histogram(np.clip(b.z[:, d], 0, 1 - 1e-12), bins=bins, range=(0, 1))
    if ha.sum() == 0 or hb.sum() == 0:
        return math.nan
    return float(np.minimum(ha / ha.sum(), hb / hb.sum()).sum())


def _fmt_value(p, v: float) -> str:
    if isinstance(p, Choice):
        return str(p.values[int(v)])
    return f"{v:.3g}"


def interval(post: Posterior, key: str, level: float = 0.9) -> tuple[float, float, float]:
    """(low, median, high) of the central ``level`` interval of ``key``'s values."""
    v = post.values(key)
    lo, hi = (1 - level) / 2, 1 - (1 - level) / 2
    return tuple(float(x) for x in np.quantile(v, [lo, 0.5, hi]))


def reading_shares(post: Posterior, controller: str) -> dict[str, float]:
    """Posterior probability of each gain reading of ``controller``."""
    key = READING + controller
    if key not in post.prior.keys:
        return {}
    p = post.prior.parameters[post.prior.keys.index(key)]
    idx = post.values(key).astype(int)
    return {v: float(np.mean(idx == i)) for i, v in enumerate(p.values)}


def analyse(posteriors: Mapping[str, Posterior], terms: Sequence[Term] = TERMS) -> dict:
    """The comparison of the posteriors (module docstring): a JSON-ready dict with
    ``summary`` (plain sentences with numbers) and the numbers behind them."""
    out: dict = {"posteriors": {}, "summary": []}
    tables = posteriors.get("tables")
    j95 = float(np.quantile(tables.column("J"), TABLES_QUANTILE)) if tables else math.nan
    out["tables_J95"] = j95
    for name, post in posteriors.items():
        text_ok = post.text_passes(terms)
        tables_ok = post.column("J") <= j95
        per_term = {t.name: float(np.mean(post.term_passes(t))) for t in terms}
        best = post.best()
        out["posteriors"][name] = {
            "samples": len(post),
            "satisfies_text": float(np.mean(text_ok)),
            "satisfies_tables": float(np.mean(tables_ok)),
            "satisfies_both": float(np.mean(text_ok & tables_ok)),
            "term_pass_rate": per_term,
            "J_median": float(np.median(post.column("J"))),
            "J_best": float(np.min(post.column("J"))),
            "scale_median": float(np.median(post.column("scale"))),
            "intervals": {
                k: interval(post, k) for k in post.prior.keys if not k.startswith(READING)
            },
            "readings": {
                k[len(READING) :]: reading_shares(post, k[len(READING) :])
                for k in post.prior.keys
                if k.startswith(READING)
            },
            "best": {
                "log_post": float(post.log_post[best]),
                "J": float(post.column("J")[best]),
                "satisfies_text": bool(text_ok[best]),
            },
            "log_evidence": post.log_evidence,
            "diagnostics": post.diagnostics,
        }
    if all(n in posteriors for n in ("tables", "text", "both")):
        # Marshall et al. 2006, Handley & Lemos 2019: R = Z_both / (Z_tables Z_text) is
        # the Bayes factor of "one rig explains both" against "each has its own rig".
        out["log_R"] = float(
            posteriors["both"].log_evidence
            - posteriors["tables"].log_evidence
            - posteriors["text"].log_evidence
        )
    pooled = [
        (name, i)
        for name, post in posteriors.items()
        for i in np.flatnonzero(post.text_passes(terms) & (post.column("J") <= j95))
    ]
    out["rigs_satisfying_both"] = len(pooled)
    out["samples_pooled"] = int(sum(len(p) for p in posteriors.values()))
    text = posteriors.get("text")
    overlaps = {}
    if tables is not None and text is not None:
        overlaps = {k: marginal_overlap(tables, text, k) for k in tables.prior.keys}
    out["overlap_tables_text"] = overlaps
    carriers = sorted((k for k, v in overlaps.items() if v < CONFLICT_OVERLAP),
                      key=lambda k: overlaps[k])  # fmt: skip
    out["conflict_parameters"] = carriers
    out["conflict"] = bool(tables is not None and text is not None and not pooled)
    out["summary"] = summary_sentences(out, posteriors)
    return out


def summary_sentences(result: dict, posteriors: Mapping[str, Posterior]) -> list[str]:
    """Plain sentences with numbers, printed verbatim by the reports."""
    s: list[str] = []
    posts = result["posteriors"]
    if "tables" in posts:
        p = posts["tables"]
        s.append(
            f"Of the posterior from {WORDS['tables']} ({p['samples']} samples), "
            f"{100 * p['satisfies_text']:.0f} % satisfy every qualitative term; its median "
            f"misfit is J = {p['J_median']:.1f} over 27 cells (model-error scale "
            f"{p['scale_median']:.2f} in log ratio, a factor {math.exp(p['scale_median']):.2f})."
        )
        worst = sorted(p["term_pass_rate"].items(), key=lambda kv: kv[1])[:3]
        s.append(
            "The terms the tables posterior fails most: "
            + ", ".join(f"{k} (passes in {100 * v:.0f} %)" for k, v in worst)
            + "."
        )
    if "text" in posts:
        p = posts["text"]
        s.append(
            f"Of the posterior from {WORDS['text']} ({p['samples']} samples), "
            f"{100 * p['satisfies_text']:.0f} % satisfy every term and "
            f"{100 * p['satisfies_tables']:.0f} % fit the cells as well as the tables "
            f"posterior's 95 % (J <= {result['tables_J95']:.1f}); its median J is "
            f"{p['J_median']:.1f}."
        )
    if "both" in posts:
        p = posts["both"]
        s.append(
            f"Of the joint posterior ({p['samples']} samples), {100 * p['satisfies_text']:.0f} "
            f"% satisfy every term and {100 * p['satisfies_tables']:.0f} % fit the cells as "
            f"well as the tables posterior's 95 %; {100 * p['satisfies_both']:.0f} % do both."
        )
    n = result["rigs_satisfying_both"]
    if n:
        s.append(
            f"{n} of the {result['samples_pooled']} sampled rigs (all three posteriors) "
            "satisfy both the tables and every qualitative term: the evidence does not "
            "conflict within this prior."
        )
    else:
        s.append(
            f"None of the {result['samples_pooled']} sampled rigs (all three posteriors) "
            "satisfies both the tables and every qualitative term: within this prior the "
            "paper's evidence conflicts."
        )
    if math.isfinite(result.get("log_R", math.nan)):
        r = result["log_R"]
        z = {k: posts[k]["log_evidence"] for k in ("both", "tables", "text")}
        verdict = (
            "the two kinds of evidence are consistent (one rig explains both as well as "
            "a rig each)" if r > -LOG_R_CONFLICT else
            "the two kinds of evidence are in tension: they prefer different rigs"
        )  # fmt: skip
        s.append(
            f"Consistency: log R = log Z_both - log Z_tables - log Z_text = {z['both']:.1f} - "
            f"({z['tables']:.1f}) - ({z['text']:.1f}) = {r:.1f} nats; {verdict} "
            f"(threshold -{LOG_R_CONFLICT:.0f} nats)."
        )
    over = result["overlap_tables_text"]
    if over:
        carriers = result["conflict_parameters"]
        if carriers:
            s.append(
                "Parameters whose tables-only and text-only marginals barely overlap (they "
                "carry the conflict): "
                + ", ".join(f"{k} (overlap {over[k]:.2f})" for k in carriers)
                + "."
            )
        else:
            low = min(over, key=lambda k: over[k])
            s.append(
                f"No parameter's tables-only and text-only marginals are disjoint; the "
                f"least overlapping is {low} ({over[low]:.2f})."
            )
    for name in ("both", "tables", "text"):
        if name in posts and posts[name]["readings"]:
            parts = []
            for ctrl, shares in posts[name]["readings"].items():
                top = max(shares, key=lambda k: shares[k])
                parts.append(f"{ctrl.upper()} {top} ({100 * shares[top]:.0f} %)")
            s.append(f"Most probable gain readings under {WORDS[name]}: " + ", ".join(parts) + ".")
    return s


def ensemble_of(
    post: Posterior,
    provenance: Mapping,
    members: int = MEMBERS,
    base: str = BASE,
) -> Ensemble:
    """The posterior's distinct particles as an ensemble, each weighted by how often the
    final cloud holds it (resampling repeats a particle by its weight); at most
    ``members`` of them, spread evenly in cloud order, the best particle (highest
    log-likelihood under the evidence) first (named ``best``)."""
    keys = np.round(post.z, 12)
    _, first, counts = np.unique(keys, axis=0, return_index=True, return_counts=True)
    order = np.argsort(first)
    first, counts = first[order], counts[order]
    best = post.best()
    best_row = int(np.flatnonzero(np.all(keys[first] == keys[best], axis=1))[0])
    others = [j for j in range(len(first)) if j != best_row]
    if len(others) > members - 1:
        others = [others[int(k)] for k in np.linspace(0, len(others) - 1, members - 1).round()]
    rows = []
    for k, j in enumerate([best_row, *others]):
        i = int(first[j])
        overrides, readings = post.prior.decode(post.z[i])
        rows.append(
            Member(
                name="best" if k == 0 else f"m{k:03d}",
                overrides={key: float(v) for key, v in overrides.items()},
                readings=readings,
                weight=float(counts[j]),
                log_posterior=float(post.log_post[i]),
            )
        )
    return Ensemble(
        members=tuple(rows),
        base=base,
        evidence=post.evidence,
        parameters=tuple(k for k in post.prior.keys if not k.startswith(READING)),
        provenance=dict(provenance),
    )


def preset_toml(member: Member, name: str, description: str, provenance: Mapping) -> str:
    """A rig preset (base ``table1``) for one member, with its ``[readings]`` and
    ``[provenance]``."""
    sections: dict[str, list[str]] = {"plant": [], "sensor": [], "timing": []}
    for key, value in member.overrides.items():
        section, _, field = key.partition(".")
        text = str(int(value)) if field == "delay_samples" else repr(float(value))
        sections[section].append(f"{field} = {text}")
    lines = [
        f'name = "{name}"',
        f'base = "{BASE}"  # values not listed: Table 1 (the table1 preset)',
        f'description = """{description}"""',
        "",
    ]
    for section in ("plant", "sensor"):
        lines += [f"[{section}]", *sections[section], ""]
    lines += ["[readings]  # the baselines' gain units that go with this rig"]
    lines += [f'{c} = "{r}"' for c, r in sorted(member.readings.items())]
    lines += ["", "[provenance]"]
    for key, value in provenance.items():
        lines.append(f"{key} = {_toml_value(value)}")
    return "\n".join(lines) + "\n"


def _toml_value(value) -> str:
    import json

    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(float(value)) if isinstance(value, float) else str(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    return json.dumps(str(value), ensure_ascii=False)


def corner_plot(posteriors: Mapping[str, Posterior], path, keys: Sequence[str] | None = None):
    """A corner plot of the posteriors (cube coordinates mapped to log10 or linear values),
    one colour per evidence; written to ``path``."""
    import corner
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    first = next(iter(posteriors.values()))
    keys = list(keys or first.prior.keys)
    labels, fig = [], None
    colours = {"tables": "tab:blue", "text": "tab:orange", "both": "tab:green"}
    for key in keys:
        p = first.prior.parameters[first.prior.keys.index(key)]
        labels.append(f"log10 {key}" if getattr(p, "log", False) else key)
    for name, post in posteriors.items():
        cols = []
        for key in keys:
            p = post.prior.parameters[post.prior.keys.index(key)]
            v = post.values(key)
            cols.append(np.log10(v) if getattr(p, "log", False) else v)
        data = np.column_stack(cols)
        if len(data) < len(keys) + 2:
            continue
        jitter = np.random.default_rng(0).normal(0, 1e-6, data.shape)
        fig = corner.corner(
            data + jitter, labels=labels, color=colours.get(name, "k"), fig=fig,
            plot_datapoints=False, plot_density=False, fill_contours=False, levels=(0.5, 0.9),
            hist_kwargs={"density": True}, label_kwargs={"fontsize": 7},
        )  # fmt: skip
    if fig is None:
        return None
    handles = [plt.Line2D([], [], color=colours.get(n, "k"), label=WORDS.get(n, n))
               for n in posteriors]  # fmt: skip
    fig.legend(handles=handles, loc="upper right", fontsize=12)
    from ehakit.outdir import atomic_path
    from ehakit.render import save_png

    with atomic_path(path) as tmp:
        save_png(fig, tmp, dpi=60)  # closes the figure
    return path


__all__ = [
    "CONFLICT_OVERLAP",
    "LOG_R_CONFLICT",
    "MEMBERS",
    "Posterior",
    "analyse",
    "corner_plot",
    "ensemble_of",
    "interval",
    "marginal_overlap",
    "preset_toml",
    "reading_shares",
    "summary_sentences",
]
