"""Tables and figures of the paper's comparison: Tables 2–4 and Figures 4–11 from simulated runs.

The simulated values are computed here from :class:`~ehakit.result.RunResult` objects; the
paper's measured values (``Scenario.paper``) are only ever printed *beside* them.
Figures are drawn on :class:`matplotlib.figure.Figure` objects with the Agg canvas, so
nothing here touches pyplot's global state or needs a display.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ehakit import __version__, jsonio
from ehakit.metrics import INDEX_UNITS
from ehakit.params.rig import Rig
from ehakit.render import Cell, Document, Table, compact, number, save_png
from ehakit.result import RunResult
from ehakit.scenario import Scenario
from ehakit.sim.run import SimulationError

#: Scenario TOML ``[paper]`` keys -> index names.
PAPER_KEYS = {"Me": "Me_deg", "mu": "mu_deg", "sigma": "sigma_deg"}
PAPER_SOURCE = "Nguyen & Ahn 2023, Tables 2-4: measured on the real rig, not simulated"


@dataclass(frozen=True)
class Outcome:
    """One run of the comparison: its result, or the divergence that stopped it."""

    scenario: Scenario
    controller: str
    result: RunResult | None = None
    failure: SimulationError | None = None

    @property
    def diverged(self) -> bool:
        """True if the run stopped with a :class:`~ehakit.SimulationError`."""
        return self.failure is not None

    def metrics(self) -> dict[str, float | None]:
        """The indexes of :data:`INDEX_UNITS` (``None`` for a diverged run)."""
        if self.result is None:
            return dict.fromkeys(INDEX_UNITS)
        values = self.result.metrics()
        return {k: values[k] for k in INDEX_UNITS}


def json_safe(obj: Any) -> Any:
    """Plain JSON data under ehakit's one convention (:func:`ehakit.jsonio.to_data`)."""
    return jsonio.to_data(obj)


def dump_json(data: Any, path: Path | None = None) -> str:
    """JSON text of ``data`` (:mod:`ehakit.jsonio`); written atomically to ``path`` if given."""
    if path is not None:
        jsonio.write_json(path, data)
    return jsonio.dumps(data)


def paper_values(scenario: Scenario, controller: str) -> dict[str, float] | None:
    """The paper's measured {Me_deg, mu_deg, sigma_deg} for this case, or ``None``."""
    row = scenario.paper.get(controller)
    if not row:
        return None
    return {PAPER_KEYS[k]: float(v) for k, v in row.items() if k in PAPER_KEYS}


def run_entry(outcome: Outcome) -> dict[str, Any]:
    """The ``results.json`` entry of one run: indexes, divergence and the paper's values."""
    entry: dict[str, Any] = dict(outcome.metrics())
    entry["diverged"] = outcome.diverged
    if outcome.failure is not None:
        entry["diverged_at_s"] = float(outcome.failure.time)
        entry["divergence"] = str(outcome.failure)
    paper = paper_values(outcome.scenario, outcome.controller)
    entry["paper"] = paper
    entry["ratio"] = cell_ratios(entry, paper)
    if outcome.result is not None:
        from ehakit.sim.preflight import run_estimate_ratios

        ratios = run_estimate_ratios(outcome.result)
        if ratios:
            entry["estimate_ratios"] = ratios
    return entry


def cell_ratios(entry: Mapping[str, Any], paper: Mapping[str, float] | None) -> dict | None:
    """sim / paper for each index the paper gives (``None`` where the run diverged)."""
    if not paper:
        return None
    out: dict[str, float | None] = {}
    for key, ref in paper.items():
        sim = entry.get(key)
        out[key] = None if sim is None or not ref else float(sim) / float(ref)
    return out


#: Fields of :class:`~ehakit.params.rig.PlantParams` that are the paper's Table 1 values
#: (and the friction shape of Sec. 4.1); every other field is an ehakit assumption.
TABLE1_FIELDS = ("Ja", "Da", "Ba", "Af", "Ct", "beta", "Dp", "V01", "V02", "tau1", "tau2")
#: Within this factor of the paper a simulated cell counts as matching it (the issue's ±25 %).
MATCH_BAND = 0.25


def departures_from_table1(rig: Rig) -> list[dict[str, Any]]:
    """Where ``rig`` differs from the ``table1`` preset (Table 1 taken literally):
    ``[{"key", "table1", "rig", "in_table1"}]``; ``in_table1`` marks a Table 1 value (the
    others are ehakit assumptions, e.g. valves, pump limit, encoder)."""
    from ehakit.params.presets import load_rig

    ref, mine = load_rig("table1").to_dict(), rig.to_dict()
    out = []
    for section in ("plant", "sensor", "timing"):
        for key, value in mine[section].items():
            base = ref[section].get(key)
            if base != value:
                out.append({
                    "key": f"{section}.{key}", "table1": base, "rig": value,
                    "in_table1": section == "plant" and key in TABLE1_FIELDS,
                })  # fmt: skip
    return out


def results_document(
    outcomes: Iterable[Outcome],
    rig: Rig,
    seed: int | None,
    provenance: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """``{"plant": rig, "version", "scenarios": {scenario: {controller: entry}}, ...}``.

    Each entry has the indexes, the paper's values and ``ratio`` (sim / paper) per cell;
    ``departures`` lists where the rig differs from Table 1, ``verdicts`` who wins each
    index per scenario, ``provenance`` what the caller adds (time taken, command).
    """
    scenarios: dict[str, dict[str, Any]] = {}
    controllers: dict[str, Any] = {}
    for oc in outcomes:
        scenarios.setdefault(oc.scenario.name, {})[oc.controller] = run_entry(oc)
        if oc.result is not None and oc.controller not in controllers:
            controllers[oc.controller] = oc.result.controller.to_dict()
    document = {
        "plant": rig.to_dict(),
        "version": __version__,
        "seed": seed,
        "units": INDEX_UNITS,
        "paper_source": PAPER_SOURCE,
        "departures": departures_from_table1(rig),
        "controllers": controllers,
        "scenarios": scenarios,
        "provenance": dict(provenance or {}),
    }
    document["verdicts"] = verdicts(document)
    return document


VERDICT_INDEXES = {"Me_deg": "Me", "mu_deg": "mu", "sigma_deg": "sigma"}


def verdicts(document: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """Per scenario and index: the controller with the lowest simulated value and the one
    with the lowest paper value, and how many simulated cells lie within ±MATCH_BAND."""
    out: dict[str, dict[str, Any]] = {}
    for scenario, entries in document["scenarios"].items():
        winners: dict[str, Any] = {}
        for key, short in VERDICT_INDEXES.items():
            sim = {c: e[key] for c, e in entries.items() if e.get(key) is not None}
            paper = {c: e["paper"][key] for c, e in entries.items() if (e.get("paper") or {})}
            winners[short] = {
                "sim": min(sim, key=sim.get) if sim else None,
                "sim_value": min(sim.values()) if sim else None,
                "paper": min(paper, key=paper.get) if paper else None,
                "paper_value": min(paper.values()) if paper else None,
            }
        ratios = [r for e in entries.values() for r in (e.get("ratio") or {}).values()]
        matched = sum(1 for r in ratios if r is not None and abs(r - 1) <= MATCH_BAND)
        winners["matched"] = {"within": matched, "of": len(ratios), "band": MATCH_BAND}
        out[scenario] = winners
    return out


def verdict_line(scenario: str, verdict: Mapping[str, Any]) -> str:
    """One line: who wins each index in simulation and on the paper's rig."""
    parts = []
    for short in VERDICT_INDEXES.values():
        v = verdict[short]
        if v["sim"] is None:
            parts.append(f"{short}: no finished run")
            continue
        if v["paper"] is None:
            paper = "no paper value"
        elif v["paper"] == v["sim"]:
            paper = "also the paper's"
        else:
            paper = f"paper: {v['paper']} {v['paper_value']:.3g}°"
        parts.append(f"{short} {v['sim']} ({v['sim_value']:.3g}°; {paper})")
    m = verdict["matched"]
    return (
        f"{scenario}: lowest "
        + ", ".join(parts)
        + f"; {m['within']} of {m['of']} cells within ±{100 * m['band']:.0f} % of the paper"
    )


# ---------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------


def _sim_paper(e: Mapping[str, Any], key: str) -> str:
    """A Markdown cell: the simulated value, and the paper's with the ratio in brackets."""
    paper, ratio = e.get("paper") or {}, e.get("ratio") or {}
    sim = number(e[key], ".3f")
    return (
        f"{sim} ({number(paper[key], '.3f')}, ×{number(ratio[key], '.2f')})"
        if key in paper
        else sim
    )


def results_markdown(document: Mapping[str, Any]) -> str:
    """Tables 2–4 as Markdown from a :func:`results_document`: simulated beside the paper."""
    table = Table(
        ["scenario", "controller", "Me sim (paper)", "mu_e sim (paper)", "sigma_e sim (paper)",
         "RMSE", "max abs u [rad/s]", "u_tv"],
        align=["left"] * 5 + ["right"] * 3,
    )  # fmt: skip
    for scenario, entries in document["scenarios"].items():
        for controller, e in entries.items():
            if e.get("diverged"):
                cells = [f"diverged at {number(e.get('diverged_at_s', 0), '.2f')} s"] * 3
                cells += ["", "", ""]
            else:
                cells = [_sim_paper(e, k) for k in ("Me_deg", "mu_deg", "sigma_deg")]
                cells += [number(e["rmse_deg"], ".3f"), number(e["u_max"], ".0f"),
                          number(e["u_tv"], ".3g")]  # fmt: skip
            table.add(scenario, controller, *cells)
    doc = Document("")
    doc.paragraph(
        f"Rig `{document['plant']['name']}`, ehakit {document['version']}. Me / mu_e / sigma_e "
        "in degrees over the last reference period: simulated, then (in brackets) the paper's "
        "measurement on the real rig and the ratio sim/paper. u_tv: total variation of u "
        "[rad/s]."
    )
    doc.table(table)
    doc.bullets([verdict_line(s, v) for s, v in (document.get("verdicts") or {}).items()])
    return doc.to_markdown()


def comparison_table(scenario: Scenario, outcomes: Iterable[Outcome], rig_name: str = ""):
    """A :class:`rich.table.Table`: one row per controller, simulated beside the paper.

    Me, mu and sigma in degrees (``sim``, ``paper`` and ``sim/paper`` columns, the ratio
    bold where it is within ±:data:`MATCH_BAND`), max|u| and total variation of u [rad/s]
    (RMSE is in results.json); a diverged run shows the time it diverged. Fits 80 columns.
    """
    title = (
        f"Table {scenario.paper_table} · {scenario.name}" if scenario.paper_table else scenario.name
    )
    on = f" on rig {rig_name}" if rig_name else ""
    columns, styles = [""], [""]
    for name in ("Me", "mu", "sigma"):
        columns += [f"{name}\nsim", f"{name}\npaper", "\n×"]
        styles += ["", "dim", ""]
    columns += ["u_max\nsim", "u_tv\nsim"]
    table = Table(
        columns,
        align=["left"] + ["right"] * (len(columns) - 1),
        styles=[*styles, "", ""],
        caption=f"{title}: {scenario.description}",
        note=f"sim = this simulation{on}; paper = measured on the real rig; ×: sim/paper. "
        f"Me, mu, sigma in deg over the last {scenario.eval_window:g} s; u_max, u_tv in rad/s.",
    )
    for oc in outcomes:
        paper = paper_values(scenario, oc.controller) or {}
        if oc.failure is not None:
            sim = {"Me_deg": "diverged", "mu_deg": f"t={oc.failure.time:.3g}s"}
            cells = [oc.controller]
            for key in ("Me_deg", "mu_deg", "sigma_deg"):
                cells += [sim.get(key, ""), number(paper.get(key), ".4f", "-"), ""]
            table.add(*(Cell(c, style="red") for c in [*cells, "", ""]))
            continue
        m = oc.metrics()
        ratios = cell_ratios(m, paper) or {}
        cells: list[Any] = [oc.controller]
        for key in ("Me_deg", "mu_deg", "sigma_deg"):
            r = ratios.get(key)
            within = r is not None and abs(r - 1) <= MATCH_BAND
            ratio = Cell(number(r, ".2f", "-"), style="bold" if within else "")
            cells += [compact(m[key], 3), number(paper.get(key), ".4f", "-"), ratio]
        table.add(*cells, compact(m["u_max"]), compact(m["u_tv"], 3))
    return table.to_rich(compact=True)


def metrics_table(result: RunResult, rig_name: str = ""):
    """A two-column :class:`rich.table.Table` of one run's indexes, with the paper's beside."""
    paper = paper_values(result.scenario, result.controller.name) or {}
    on = f" on rig {rig_name}" if rig_name else ""
    table = Table(
        ["index", "sim", "paper", "unit"],
        align=["left", "right", "right", "left"],
        styles=["", "", "dim", ""],
        caption=f"{result.controller.name} · {result.scenario.name}{on}",
        note=f"indexes over the last {result.scenario.eval_window:g} s; "
        "paper = measured on the real rig",
    )
    for key, value in result.metrics().items():
        table.add(key, compact(value, 6), number(paper.get(key), ".4f", "-"),
                  INDEX_UNITS.get(key, ""))  # fmt: skip
    return table.to_rich()


# ---------------------------------------------------------------------------------------
# Figures 4-11
# ---------------------------------------------------------------------------------------

Grid = dict[tuple[str, str], Outcome]

#: Colour and line style per controller, so that no curve hides another of the same look.
STYLES = {"esmobc": ("C3", "-"), "pid": ("C0", "--"), "pidvff": ("C2", "-."), "stw": ("C1", ":")}
DEG = "°"


def _style(name: str, i: int) -> tuple[str, str]:
    return STYLES.get(name, (f"C{4 + i % 6}", "-"))


def _new_figure(rows: int = 1, height: float = 3.2, sharex: bool = True):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(8, height * rows if rows > 1 else height), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 1, sharex=sharex, squeeze=False)[:, 0]
    return fig, axes


def _two_columns(rows: int, height: float, width: float = 11.0, sharey: bool = True):
    """A figure of ``rows`` x 2 panels: the whole run (left) and a zoom (right); one y-scale
    for all panels if ``sharey``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, max(3.0, height * rows)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, 2, squeeze=False, sharey=sharey, width_ratios=[2.2, 1.0])
    for col in (0, 1):
        for ax in axes[1:, col]:
            ax.sharex(axes[0, col])
    return fig, axes


def _finished(grid: Grid, scenario: str, controllers: list[str]) -> list[RunResult]:
    return [
        oc.result
        for name in controllers
        if (oc := grid.get((scenario, name))) is not None and oc.result is not None
    ]


#: Longest zoom of the error and command figures [s]: long enough for the fast sine's period.
ZOOM_MAX = 2.0


def _zoom_window(r: RunResult) -> tuple[tuple[float, float], str]:
    """The zoom of Figs. 5-7 and 11 and its label: the last reference period if it lasts at
    most :data:`ZOOM_MAX`, else :data:`ZOOM_MAX` around the top reversal in the index window."""
    t_end = float(r.time[-1])
    period = r.scenario.reference.period
    if period <= ZOOM_MAX:
        return (t_end - period, t_end), "last reference period"
    w = slice(r.eval_start, None)
    t0 = float(r.time[w][int(np.argmax(r["ref"][w]))])
    lo = min(max(float(r.time[0]), t0 - ZOOM_MAX / 2), t_end - ZOOM_MAX)
    return (lo, lo + ZOOM_MAX), f"{ZOOM_MAX:g} s at the top reversal"


def _reversal_window(r: RunResult) -> tuple[float, float]:
    """A window around the top reversal of the reference in the index window [s]."""
    w = slice(r.eval_start, None)
    t, ref = r.time[w], r["ref"][w]
    t0 = float(t[int(np.argmax(ref))])
    half = 0.15 * min(r.scenario.reference.period, r.scenario.eval_window)
    return max(float(r.time[0]), t0 - half), min(float(r.time[-1]), t0 + half)


def _span(t: np.ndarray, lo: float, hi: float) -> slice:
    i0, i1 = np.searchsorted(t, [lo, hi])
    return slice(int(i0), int(max(i1, i0 + 1)))


def _panels(whole, zoom, t: np.ndarray, lo: float, hi: float):
    """``(panel, samples)`` pairs: the whole run, and the zoom's window plus one sample
    either side (a zoom panel draws only what it shows: the figures save 1.5x faster)."""
    i0, i1 = np.searchsorted(t, [lo, hi])
    return ((whole, slice(None)), (zoom, slice(max(int(i0) - 1, 0), int(i1) + 1)))


def _shade_window(ax, result: RunResult) -> None:
    t = result.time
    ax.axvspan(t[result.eval_start], t[-1], color="0.92", zorder=0, lw=0)


def _missing(ax, outcome: Outcome | None, what: str) -> None:
    if outcome is None:
        text = f"{what}: not run"
    else:
        text = f"{what}: diverged at t = {outcome.failure.time:.3f} s"
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="red")


def fig_tracking(grid: Grid, scenario: str, controllers: list[str]):
    """Figure 4: reference and every controller's angle [deg], whole run and a zoom.

    The reference is a wide grey band under the runs and each controller has its own colour
    and dash, so every legend entry stays visible; the right panel zooms on the top
    reversal of the reference in the index window (marked by a box on the left).
    """
    from matplotlib.patches import Rectangle

    fig, axes = _two_columns(1, 4.2, sharey=False)
    ax, zoom = axes[0]
    runs = _finished(grid, scenario, controllers)
    for name in controllers:
        oc = grid.get((scenario, name))
        if oc is not None and oc.result is None:
            ax.plot([], [], " ", label=f"{name}: diverged at t = {oc.failure.time:.3f} s")
    if not runs:
        ax.text(0.5, 0.5, "no run finished", ha="center", transform=ax.transAxes, color="red")
    else:
        first = runs[0]
        lo, hi = _reversal_window(first)
        cut = _span(first.time, lo, hi)
        for target, part in _panels(ax, zoom, first.time, lo, hi):
            target.plot(first.time[part], np.degrees(first["ref"][part]), color="0.7", lw=4.0,
                        solid_capstyle="butt", label="reference x1d", zorder=1)  # fmt: skip
        values = [np.degrees(first["ref"][cut])]
        for i, name in enumerate(controllers):
            oc = grid.get((scenario, name))
            if oc is None or oc.result is None:
                continue
            r = oc.result
            color, dash = _style(name, i)
            me = r.metrics()["Me_deg"]
            for target, part in _panels(ax, zoom, r.time, lo, hi):
                target.plot(r.time[part], np.degrees(r["theta"][part]), color=color, ls=dash,
                            lw=1.2, label=f"{name} (Me {me:.3g}{DEG})", zorder=2 + i)  # fmt: skip
            values.append(np.degrees(r["theta"][_span(r.time, lo, hi)]))
        y = np.concatenate(values)
        pad = 0.08 * max(float(np.ptp(y)), 1e-3)
        y0, y1 = float(y.min()) - pad, float(y.max()) + pad
        zoom.set_xlim(lo, hi)
        zoom.set_ylim(y0, y1)
        ax.add_patch(Rectangle((lo, y0), hi - lo, y1 - y0, fill=False, ec="k", lw=0.8, zorder=9))
        zoom.set_title(f"zoom: top reversal, t = {lo:.3g}-{hi:.3g} s", fontsize="medium")
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.01), ncols=3, fontsize="small",
                  frameon=False)  # fmt: skip
    ax.set(xlabel="time [s]", ylabel="angle [deg]")
    zoom.set(xlabel="time [s]")
    fig.suptitle(f"Tracking, {scenario} (cf. Fig. 4)")
    return fig


def fig_errors(grid: Grid, scenario: str, controllers: list[str], number: int):
    """Figures 5-7: tracking error e1 = theta - x1d [deg] of each controller.

    Left: the whole run (grey band: the index window); right: a zoom (:func:`_zoom_window`).
    Every panel has the same y-scale, set by the largest |e1| in the index window, so the
    controllers compare by eye; a transient beyond it is clipped and its peak written in.
    """
    fig, axes = _two_columns(len(controllers), 1.75)
    runs = _finished(grid, scenario, controllers)
    limit = max((np.abs(np.degrees(r.error[r.eval_start :])).max() for r in runs), default=1.0)
    limit = 1.15 * max(float(limit), 1e-6)
    for i, (row, name) in enumerate(zip(axes, controllers, strict=True)):
        ax, zoom = row
        oc = grid.get((scenario, name))
        if oc is None or oc.result is None:
            _missing(ax, oc, name)
            ax.set_ylabel(f"{name}\ne1 [deg]")
            continue
        r = oc.result
        color, _ = _style(name, i)
        e = np.degrees(r.error)
        (lo, hi), zoom_label = _zoom_window(r)
        _shade_window(ax, r)
        for target, part in _panels(ax, zoom, r.time, lo, hi):
            target.plot(r.time[part], e[part], color=color, lw=0.7)
            target.axhline(0.0, color="k", lw=0.5)
        zoom.set_xlim(lo, hi)
        if i == 0:
            zoom.set_title(f"zoom: {zoom_label}", fontsize="medium")
        m = r.metrics()
        ax.text(0.005, 0.96, f"Me {m['Me_deg']:.3g}{DEG}, mu {m['mu_deg']:.3g}{DEG}",
                transform=ax.transAxes, va="top", fontsize="small",
                bbox={"fc": "white", "ec": "none", "alpha": 0.8})  # fmt: skip
        peak = float(np.abs(e).max())
        if peak > limit:
            ax.text(0.995, 0.96, f"transient peak {peak:.3g}{DEG} (clipped)",
                    transform=ax.transAxes, va="top", ha="right", fontsize="small",
                    color="0.3")  # fmt: skip
        ax.set_ylabel(f"{name}\ne1 [deg]")
        zoom.tick_params(labelleft=True)
    axes[0, 0].set_ylim(-limit, limit)
    axes[0, 0].set_title("whole run; grey: index window", fontsize="medium")
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle(
        f"Tracking errors, {scenario} (cf. Fig. {number}); "
        f"every panel on the same scale, ±{limit:.3g}{DEG}"
    )
    return fig


#: Moving-average window of the estimate figures [s]: about one observer time constant
#: (1/w = 8.3 ms at w = 120 rad/s), to separate what the estimate follows from sample chatter.
AVERAGE_WINDOW = 0.01


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1 or len(x) < n:
        return x
    kernel = np.ones(n) / n
    return np.convolve(x, kernel, mode="same")


def xhe_target(result: RunResult) -> np.ndarray:
    """What x^e converges to when x^3 = x3 + d1: d2 + ḋ1 + Kb·Ct·d1 [rad/s³]
    (:func:`ehakit.estimation.estimate_targets`)."""
    from ehakit.estimation import estimate_targets

    return estimate_targets(result, result.controller.model, result.rig.timing.sample_time)["xhe"]


#: Per ESMO estimate: the figure's title, the estimate's symbol, the unit, and extra truth
#: curves drawn beside the target (log column, label).
ESTIMATE_FIGURES = {
    "xh2": ("Velocity estimate", "x̂2", "rad/s", ()),
    "xh3": ("Pressure-term estimate", "x̂3", "rad/s²", (("x3", "true x3 = Da·PL/Ja"),)),
    "xhe": ("Disturbance estimate", "x̂e", "rad/s³", (("d2", "true d2 (matched)"),)),
}


def _limits(*arrays: np.ndarray, pad: float = 0.12) -> tuple[float, float]:
    y = np.concatenate([np.asarray(a, float).ravel() for a in arrays])
    y = y[np.isfinite(y)]
    if y.size == 0:
        return -1.0, 1.0
    lo, hi = float(y.min()), float(y.max())
    margin = pad * max(hi - lo, 1e-9 * max(abs(lo), abs(hi), 1.0))
    return lo - margin, hi + margin


def fig_estimate(oc: Outcome | None, name: str):
    """Figures 8-10: one ESMO estimate (``xh2``, ``xh3``, ``xhe``) against what it converges
    to (:func:`ehakit.estimation.estimate_targets`), the whole run (left) and a zoom on the
    top reversal as in Fig. 4 (right).

    Upper panels: the estimate (orange) with its target drawn on top (black), on the
    target's y-scale, so the truth stays visible however much the estimate chatters (a
    clipped estimate is said in the panel). Lower panels: the estimation error, per sample
    and averaged over :data:`AVERAGE_WINDOW` (the part that persists beyond sample
    chatter). The error panel's title gives the error ratio rms(error) / rms(target) over
    the index window (0 perfect, 1 what an estimate of 0 scores), per sample and averaged.
    """
    from ehakit.estimation import PAPER_FIGURES, TARGET_LABELS, error_ratio, estimate_targets

    title, symbol, unit, extras = ESTIMATE_FIGURES[name]
    number = PAPER_FIGURES[name]
    fig, axes = _two_columns(2, 2.5, sharey=False)
    (ax, zoom), (err, err_zoom) = axes
    where = "fast-light, ESMOBC"
    if oc is None or oc.result is None:
        _missing(ax, oc, "esmobc")
    else:
        r = oc.result
        where = f"{r.scenario.name}, {r.controller.name.upper()}"
        target = estimate_targets(r, r.controller.model, r.rig.timing.sample_time)[name]
        estimate = r[name]
        n = max(1, round(AVERAGE_WINDOW / r.rig.timing.sample_time))
        miss = estimate - target
        miss_s = _moving_average(miss, n)
        w = slice(r.eval_start, None)
        ratio = float(error_ratio(estimate[w], target[w]))
        ratio_s = float(error_ratio(target[w] + miss_s[w], target[w]))
        lo, hi = _reversal_window(r)
        cut = _span(r.time, lo, hi)
        avg = f"{AVERAGE_WINDOW * 1e3:g} ms average"
        for panel, part in _panels(ax, zoom, r.time, lo, hi):
            t = r.time[part]
            panel.plot(t, estimate[part], color="C1", lw=0.7, label=f"ESMO {symbol}", zorder=1)
            for column, label in extras:
                panel.plot(t, r[column][part], color="C0", ls="--", lw=0.9, label=label, zorder=3)
            what = f"{TARGET_LABELS[name]} (what {symbol} estimates)"
            panel.plot(t, target[part], color="k", lw=0.9, label=what, zorder=4)
        for panel, part in _panels(err, err_zoom, r.time, lo, hi):
            t = r.time[part]
            panel.plot(t, miss[part], color="C3", lw=0.4, alpha=0.35, label="per sample")
            panel.plot(t, miss_s[part], color="C3", lw=1.1, label=avg)
            panel.axhline(0.0, color="k", lw=0.5)
        extra_cols = [r[c] for c, _ in extras]
        ax.set_ylim(*_limits(target, *extra_cols))
        zoom.set_ylim(*_limits(target[cut], *(x[cut] for x in extra_cols)))
        zoom.set_xlim(lo, hi)
        err_zoom.set_xlim(lo, hi)
        bound = float(np.percentile(np.abs(miss[w]), 99.5)) if miss[w].size else 1.0
        err.set_ylim(-1.15 * bound, 1.15 * bound)
        err_zoom.set_ylim(*_limits(miss[cut]))
        shown = ax.get_ylim()
        if estimate[w].min() < shown[0] or estimate[w].max() > shown[1]:
            ax.text(0.995, 0.03, f"per-sample {symbol} clipped: range {estimate[w].min():.3g} "
                    f"to {estimate[w].max():.3g}", transform=ax.transAxes, ha="right",
                    fontsize="x-small", color="0.3")  # fmt: skip
        ax.legend(loc="lower left", bbox_to_anchor=(0.0, 1.02), ncols=4, fontsize="x-small",
                  frameon=False)  # fmt: skip
        err.legend(loc="upper right", fontsize="x-small", framealpha=0.85)
        err.set_title(f"error rms / target rms over the index window: {ratio:.2f} per sample, "
                      f"{ratio_s:.2f} for the {avg} of the error (0 perfect, 1 explains "
                      "nothing)", fontsize="small")  # fmt: skip
        zoom.set_title(f"zoom: top reversal, t = {lo:.3g}-{hi:.3g} s", fontsize="medium")
        _shade_window(ax, r)
        _shade_window(err, r)
    ax.set_ylabel(f"[{unit}]")
    err.set_ylabel(f"{symbol} - target [{unit}]")
    err.set_xlabel("time [s]")
    err_zoom.set_xlabel("time [s]")
    fig.suptitle(f"{title}, {where} (cf. Fig. {number})")
    return fig


def fig_control_input(grid: Grid, scenario: str, controllers: list[str]):
    """Figure 11: every controller's pump-speed command u [rad/s], on one y-scale.

    Left the whole run, right a zoom (:func:`_zoom_window`); each panel states TV(u) (total
    variation over the index window), max|u| and the share of samples at the pump limit.
    """
    fig, axes = _two_columns(len(controllers), 1.75)
    runs = _finished(grid, scenario, controllers)
    top = max((float(np.abs(r["u"]).max()) for r in runs), default=1.0)
    for i, (row, name) in enumerate(zip(axes, controllers, strict=True)):
        ax, zoom = row
        oc = grid.get((scenario, name))
        ax.set_ylabel(f"{name}\nu [rad/s]")
        if oc is None or oc.result is None:
            _missing(ax, oc, name)
            continue
        r = oc.result
        color, _ = _style(name, i)
        (lo, hi), zoom_label = _zoom_window(r)
        for target, part in _panels(ax, zoom, r.time, lo, hi):
            target.plot(r.time[part], r["u"][part], color=color, lw=0.6)
            if math.isfinite(r.u_limit) and r.u_limit <= 1.5 * top:
                for sign in (1, -1):
                    target.axhline(sign * r.u_limit, color="r", lw=0.6, ls=":")
        zoom.set_xlim(lo, hi)
        if i == 0:
            zoom.set_title(f"zoom: {zoom_label}", fontsize="medium")
        zoom.tick_params(labelleft=True)
        m = r.metrics()
        ax.text(0.005, 0.96,
                f"TV(u) {m['u_tv']:.3g} rad/s, max|u| {m['u_max']:.4g} rad/s, "
                f"at limit {100 * m['sat_frac']:.0f} %",
                transform=ax.transAxes, va="top", fontsize="small",
                bbox={"fc": "white", "ec": "none", "alpha": 0.8})  # fmt: skip
    axes[0, 0].set_ylim(-1.08 * top, 1.08 * top)
    axes[0, 0].set_title("whole run (red dotted: pump limit)", fontsize="medium")
    axes[-1, 0].set_xlabel("time [s]")
    axes[-1, 1].set_xlabel("time [s]")
    fig.suptitle(f"Control input u, {scenario}, every controller on one scale (cf. Fig. 11)")
    return fig


FIGURES: dict[str, Callable[[Grid, list[str]], Any]] = {
    "fig4_tracking_slow-light": lambda g, c: fig_tracking(g, "slow-light", c),
    "fig4_tracking_slow-heavy": lambda g, c: fig_tracking(g, "slow-heavy", c),
    "fig4_tracking_fast-light": lambda g, c: fig_tracking(g, "fast-light", c),
    "fig5_errors_slow-light": lambda g, c: fig_errors(g, "slow-light", c, 5),
    "fig6_errors_slow-heavy": lambda g, c: fig_errors(g, "slow-heavy", c, 6),
    "fig7_errors_fast-light": lambda g, c: fig_errors(g, "fast-light", c, 7),
    "fig8_velocity_fast-light": lambda g, c: fig_estimate(g.get(("fast-light", "esmobc")), "xh2"),
    "fig9_pressure_term_fast-light": lambda g, c: fig_estimate(
        g.get(("fast-light", "esmobc")), "xh3"
    ),
    "fig10_disturbance_fast-light": lambda g, c: fig_estimate(
        g.get(("fast-light", "esmobc")), "xhe"
    ),
    "fig11_control_input_fast-light": lambda g, c: fig_control_input(g, "fast-light", c),
}
"""The paper's Figures 4-11 (Fig. 4 for every scenario), by file stem."""

FIGURE_CAPTIONS = {
    "fig4_tracking_slow-light": "Fig. 4, slow-light: reference and angle of every controller, "
    "with a zoom on the top reversal.",
    "fig4_tracking_slow-heavy": "Fig. 4 (the paper shows slow-light only), slow-heavy.",
    "fig4_tracking_fast-light": "Fig. 4 (the paper shows slow-light only), fast-light.",
    "fig5_errors_slow-light": "Fig. 5: tracking errors, slow-light, every panel on one scale.",
    "fig6_errors_slow-heavy": "Fig. 6: tracking errors, slow-heavy, every panel on one scale.",
    "fig7_errors_fast-light": "Fig. 7: tracking errors, fast-light, every panel on one scale.",
    "fig8_velocity_fast-light": "Fig. 8: ESMO velocity estimate x̂2 against the true velocity "
    "x2 (black, on top), whole run and a zoom on the top reversal; below, the error.",
    "fig9_pressure_term_fast-light": "Fig. 9: ESMO pressure-term estimate x̂3 against x3 + d1, "
    "what it converges to (black, on top), and the true x3; below, the error.",
    "fig10_disturbance_fast-light": "Fig. 10: ESMO disturbance estimate x̂e against "
    "d2 + ḋ1 + Kb·Ct·d1, what it converges to (black, on top), and the true d2; below, the "
    "error.",
    "fig11_control_input_fast-light": "Fig. 11: the pump-speed command of every controller "
    "(the paper shows ESMOBC only), one scale.",
}
"""A caption per figure of :data:`FIGURES` (for report.html)."""

#: The estimate each of Figs. 8-10 shows, and the run it comes from.
FIGURE_ESTIMATES = {
    "fig8_velocity_fast-light": "xh2",
    "fig9_pressure_term_fast-light": "xh3",
    "fig10_disturbance_fast-light": "xhe",
}


def figure_caption(stem: str, document: Mapping[str, Any]) -> str:
    """:data:`FIGURE_CAPTIONS` ``[stem]``, with the error ratio of Figs. 8-10's estimate
    (rms(error) / rms(target) over the index window, from ``document``) appended."""
    caption = FIGURE_CAPTIONS.get(stem, stem)
    name = FIGURE_ESTIMATES.get(stem)
    if name is None:
        return caption
    entry = document.get("scenarios", {}).get("fast-light", {}).get("esmobc") or {}
    ratio = (entry.get("estimate_ratios") or {}).get(name)
    if ratio is None:
        return caption + " (run not finished: no error ratio)"
    from ehakit.estimation import EXPLAINS_NOTHING

    verdict = "explains little of its target" if ratio > EXPLAINS_NOTHING else "follows its target"
    return (
        f"{caption} Error rms / target rms over the index window: {ratio:.2f} (0 perfect, "
        f"1 what an estimate of 0 scores): the estimate {verdict} on this rig."
    )


def write_figures(
    outcomes: Iterable[Outcome], out_dir: Path, on_figure: Callable[[str], None] | None = None
) -> list[Path]:
    """Draw :data:`FIGURES` from the runs and save them as ``out_dir/<stem>.png``.

    A figure whose run diverged (or is missing) is still written, with a note saying so.
    ``on_figure(stem)`` is called after each file (for progress). Returns the paths.
    """
    outcomes = list(outcomes)
    grid: Grid = {(oc.scenario.name, oc.controller): oc for oc in outcomes}
    controllers = list(dict.fromkeys(oc.controller for oc in outcomes))
    from ehakit.outdir import atomic_path

    out_dir = Path(out_dir)
    paths = []
    for stem, draw in FIGURES.items():
        path = out_dir / f"{stem}.png"
        with atomic_path(path) as tmp:  # recorded by the output folder, then renamed
            save_png(draw(grid, controllers), tmp)
        paths.append(path)
        if on_figure is not None:
            on_figure(stem)
    return paths
