"""After the search: evaluate the twin on every cell, check plausibility, measure sensitivity,
and write ``calibration.json``, ``report.md``, a figure and the preset TOML.

Only the fitted cells (Tables 2 and 4, baselines) were seen by the search. Here the twin is
also run on the hold-out (Table 3, baselines) and on ESMOBC (prediction); their paper values
are printed beside the simulated ones and never fed back.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ehakit import __version__, jsonio
from ehakit.calibration.driver import CalibrationSetup, SearchState
from ehakit.calibration.objective import CellKey, log_ratio, plausibility_penalty, score
from ehakit.calibration.space import CATALOGUE, FIXED, Parameter
from ehakit.calibration.targets import INDEX_COLUMNS, Cell, paper_cells
from ehakit.metrics import oscillation
from ehakit.params.rig import PlantParams, Rig
from ehakit.sim.batch import RunSpec, simulate_batch
from ehakit.sim.kernel import COL

RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
# Relative step of the sensitivity table; parameters at zero step by this share of their span.
SENSITIVITY_STEP = 0.10
# A load-pressure peak counts towards a limit cycle if it stands out by this much [Pa]:
# about a third of Table 1's friction pressure Af/Da (1.7 MPa).
LIMIT_CYCLE_PROMINENCE_PA = 0.5e6
# More such peaks per reference period than this is a limit cycle, not smooth tracking
# (which gives about one per period: the friction pressure flips at each reversal).
LIMIT_CYCLE_PEAKS = 4.0


@dataclass(frozen=True)
class Outcome:
    """The calibrated twin evaluated on all 36 cells, with plausibility and sensitivity."""

    values: dict[str, float]
    searched: dict[str, float]
    gain_units: str
    rig: Rig
    cells: list[dict]
    objective: float
    penalty: float
    plausibility: list[dict]
    sensitivity: list[dict]
    screen: list[dict]
    whatifs: list[dict]


def cell_rows(cells: Sequence[Cell], sims: Mapping[CellKey, float]) -> list[dict]:
    """The calibration.json cell layout: table, scenario, controller, index, paper, sim, role."""
    rows = []
    for c in cells:
        sim = sims.get(c.key, math.nan)
        rows.append(
            {
                **c.to_dict(),
                "sim": None if not math.isfinite(sim) else float(sim),
                "error_pct": None if not math.isfinite(sim) else 100.0 * (sim / c.paper - 1.0),
            }
        )
    return rows


def reduce_logs(runs: Sequence[RunSpec], workers: int | None, fn, per: int = 4) -> list:
    """``fn(run, log, table_row)`` for every run, simulated ``per`` at a time with full logs
    (so memory stays at a few logs however many runs)."""
    out = []
    for c0 in range(0, len(runs), per):
        chunk = list(runs[c0 : c0 + per])
        batch = simulate_batch(chunk, workers=workers, keep_logs=True)
        for run, log, row in zip(chunk, batch.logs, batch.table.itertuples(), strict=True):
            out.append(fn(run, log, row))
    return out


def at_limit_share(run: RunSpec, log: np.ndarray) -> float:
    """Share of the evaluation window with the command at the pump limit.

    The controller clamps u at the limit and the driver then subtracts its deadband, so
    ``u_drive`` (and the batch table's ``sat_frac``) never reaches the limit when the
    deadband is nonzero; the command ``u`` does.
    """
    start = run.scenario.eval_start(run.rig.timing.sample_time)
    window = log[start:, COL["u"]]
    if not len(window):
        return math.nan
    return float(np.mean(np.abs(window) >= run.rig.plant.pump_speed_max * (1 - 1e-9)))


def plausibility(rig: Rig, controllers: Mapping, scenarios: Mapping, workers: int | None):
    """Peak pump speed, chamber pressures against the relief setting and vapour pressure,
    valve activity (whole run), and the load pressure's limit-cycle content (evaluation
    window), for every controller and scenario on ``rig``."""
    pairs = [(s, c) for s in scenarios for c in controllers]
    runs = [RunSpec(controllers[c], scenarios[s], rig) for s, c in pairs]
    p = rig.plant
    relief = p.p_tank + p.relief_setting

    def row_of(run: RunSpec, log: np.ndarray, row) -> dict:
        dt = run.rig.timing.sample_time
        window = log[run.scenario.eval_start(dt) :]
        period = run.scenario.reference.period
        if not math.isfinite(period):  # constant reference: count per window instead
            period = len(window) * dt
        cycle = {"osc_per_period": math.nan, "osc_swing": math.nan}
        if len(window) >= 3:
            load_pressure = window[:, COL["p1"]] - window[:, COL["p2"]]
            cycle = oscillation(load_pressure, dt, period, LIMIT_CYCLE_PROMINENCE_PA)
        pmax = float(max(log[:, COL["p1"]].max(), log[:, COL["p2"]].max()))
        pmin = float(min(log[:, COL["p1"]].min(), log[:, COL["p2"]].min()))
        nmax = float(np.abs(log[:, COL["pump_speed"]]).max())
        return {
            "scenario": run.scenario.name,
            "controller": run.controller.name,
            "diverged": bool(row.diverged),
            "reason": row.reason,
            "pump_speed_max_rad_s": nmax,
            "pump_speed_max_rpm": nmax * RPM_PER_RAD_S,
            "pressure_max_pa": pmax,
            "relief_crack_pa": relief,
            "pressure_min_pa": pmin,
            "vapour_pa": p.p_vapour,
            "cavitation": bool(pmin < p.p_vapour + 1e4),
            "relief_flow_max_m3_s": float(max(log[:, COL["qv3"]].max(), log[:, COL["qv4"]].max())),
            "makeup_flow_max_m3_s": float(max(log[:, COL["qv5"]].max(), log[:, COL["qv6"]].max())),
            "sat_frac": at_limit_share(run, log),
            "load_pressure_peaks_per_period": cycle["osc_per_period"],
            "load_pressure_swing_pa": cycle["osc_swing"],
            "limit_cycle": bool(cycle["osc_per_period"] > LIMIT_CYCLE_PEAKS),
        }

    return reduce_logs(runs, workers, row_of)


def _step(param: Parameter | None, key: str, value: float) -> tuple[float, str]:
    """Perturbed value for the sensitivity table and how it was made."""
    meta = {f.name: f.metadata for f in dataclasses.fields(PlantParams)}[key.partition(".")[2]]
    hi = meta["hi"] if param is None else param.hi
    lo = meta["lo"] if param is None else param.lo
    if value == 0.0:
        span = (hi - lo) if math.isfinite(hi - lo) else 1.0
        return SENSITIVITY_STEP * span, f"0 -> {SENSITIVITY_STEP:.0%} of bound span"
    up = value * (1.0 + SENSITIVITY_STEP)
    if up > meta["hi"]:
        return value * (1.0 - SENSITIVITY_STEP), "-10 % (at the rig's upper limit)"
    return up, "+10 %"


def sensitivity(
    setup: CalibrationSetup,
    gain_units: str,
    values: Mapping[str, float],
    cells: Sequence[Cell],
    base_sims: Mapping[CellKey, float],
    workers: int | None,
) -> list[dict]:
    """Relative change [%] of every cell per +10 % of each fitted and fixed parameter."""
    obj = setup.objective(gain_units, workers)
    fixed_now = obj.fixed_rig.plant
    entries: list[tuple[str, str, float, float, str]] = []
    for p in setup.space.params:
        new, how = _step(p, p.key, values[p.key])
        entries.append((p.key, "fitted", values[p.key], new, how))
    for key in setup.fixed:
        old = float(getattr(fixed_now, key.partition(".")[2]))
        new, how = _step(CATALOGUE.get(key), key, old)
        entries.append((key, "fixed", old, new, how))
    value_sets = [{**values, key: new} for key, _, _, new, _ in entries]
    results = obj.simulate(value_sets, cells, peaks=False)
    fit = [c for c in cells if c.role == "fit"]
    j0 = score(base_sims, fit)
    rows = []
    for (key, kind, old, new, how), res in zip(entries, results, strict=True):
        sims, failed = res.sims, res.diverged
        change = {}
        for c in cells:
            a, b = base_sims.get(c.key, math.nan), sims.get(c.key, math.nan)
            change["/".join(c.key)] = 100.0 * (b / a - 1.0) if a > 0 and math.isfinite(b) else None
        rows.append(
            {
                "key": key,
                "kind": kind,
                "value": old,
                "perturbed": new,
                "step": how,
                "delta_objective": score(sims, fit) - j0,
                "change_pct": change,
                "diverged": list(failed),
            }
        )
    return rows


# What-if variants of the ESMOBC prediction: (label, plant overrides, ESMOBC overrides).
# None of them is fitted; they show which property of the twin the prediction hangs on.
def _whatif_variants(rig: Rig) -> list[tuple[str, dict, dict]]:
    p = rig.plant
    return [
        ("as fitted", {}, {}),
        ("ESMOBC model Dp = twin Dp", {}, {"model.Dp": p.Dp}),
        ("ideal motor (no lag)", {"plant.motor_time_constant": 0.0}, {}),
        ("no driver deadband", {"plant.driver_deadband": 0.0}, {}),
        ("no air", {"plant.air_fraction": 0.0}, {}),
        (
            "ideal motor, no deadband, model Dp = twin Dp",
            {"plant.motor_time_constant": 0.0, "plant.driver_deadband": 0.0},
            {"model.Dp": p.Dp},
        ),
    ]


def prediction_whatifs(
    setup: CalibrationSetup,
    gain_units: str,
    values: Mapping[str, float],
    cells: Sequence[Cell],
    workers: int | None,
) -> list[dict]:
    """ESMOBC on variants of the twin, with the baselines' J on the same plant variant.

    Not part of the fit or of the prediction: an investigation of what the prediction
    depends on (plant variants change the baselines too, so their J is shown beside).
    """
    obj = setup.objective(gain_units, workers)
    rig = obj.twin(values)
    esmobc = obj.controllers["esmobc"]
    pred = [c for c in cells if c.role == "prediction"]
    fit = [c for c in cells if c.role == "fit"]
    runs, owner, logged, logged_owner = [], [], [], []
    variants = _whatif_variants(rig)
    for i, (_, plant_over, ctrl_over) in enumerate(variants):
        twin = rig.with_overrides(plant_over) if plant_over else rig
        ctrl = esmobc.with_overrides(ctrl_over) if ctrl_over else esmobc
        for s in dict.fromkeys(c.scenario for c in pred):
            logged.append(RunSpec(ctrl, obj.scenario(s), twin))
            logged_owner.append((i, s, "esmobc"))
        if plant_over:
            for s, name in sorted({(c.scenario, c.controller) for c in fit}):
                runs.append(RunSpec(obj.controllers[name], obj.scenario(s), twin))
                owner.append((i, s, name))
    sims: list[dict] = [{} for _ in variants]

    def store(i, s, name, row, sat):
        for index, column in INDEX_COLUMNS.items():
            sims[i][(s, name, index)] = math.nan if row.diverged else float(getattr(row, column))
        sims[i][(s, name, "sat")] = sat

    rows = reduce_logs(logged, workers, lambda run, log, row: (row, at_limit_share(run, log)))
    for (row, sat), (i, s, name) in zip(rows, logged_owner, strict=True):
        store(i, s, name, row, sat)
    if runs:
        table = simulate_batch(runs, workers=workers).table
        for row, (i, s, name) in zip(table.itertuples(index=False), owner, strict=True):
            store(i, s, name, row, None)
    out = []
    for (label, plant_over, ctrl_over), got in zip(variants, sims, strict=True):
        rows = {}
        for c in pred:
            v = got.get(c.key, math.nan)
            rows["/".join(c.key)] = None if not math.isfinite(v) else v
        sat = {s: got.get((s, "esmobc", "sat")) for s in dict.fromkeys(c.scenario for c in pred)}
        out.append(
            {
                "variant": label,
                "plant": plant_over,
                "esmobc": ctrl_over,
                "cells": rows,
                "esmobc_sat_frac": sat,
                "baseline_objective": score(got, fit) if plant_over else None,
            }
        )
    return out


def unidentified(
    setup: CalibrationSetup, gain_units: str, values: Mapping[str, float], workers: int | None
) -> list[str]:
    """Fitted parameters the fit never saw: at their start value every fitted index is the
    same bit for bit (e.g. a pump limit the baselines' commands never reach).

    Their fitted value is an accident of the search, yet it may move the hold-out or the
    prediction, so the twin takes the documented start value instead.
    """
    obj = setup.objective(gain_units, workers)
    moved = [p for p in setup.space.params if values[p.key] != p.start]
    if not moved:
        return []
    variants = [dict(values)] + [{**values, p.key: p.start} for p in moved]
    results = obj.simulate(variants, peaks=False)
    base = results[0].sims
    same = []
    for p, res in zip(moved, results[1:], strict=True):
        if not res.diverged and all(res.sims[k] == base[k] for k in base):
            same.append(p.key)
    return same


def evaluate_outcome(
    setup: CalibrationSetup, state: SearchState, workers: int | None = None
) -> Outcome:
    """Run the calibrated twin on every cell; add plausibility, sensitivity and the screen.

    Fitted parameters found :func:`unidentified` are set to their start values first.
    """
    chosen = state.stages[state.chosen]
    values = dict(chosen.best["values"])
    reset = unidentified(setup, state.chosen, values, workers)
    searched = {k: values[k] for k in reset}
    for key in reset:
        values[key] = next(p.start for p in setup.space.params if p.key == key)
    obj = setup.objective(state.chosen, workers)
    cells = paper_cells()
    (res,) = obj.simulate([values], cells, peaks=False)
    sims = res.sims
    rig = obj.twin(values)
    rig = dataclasses.replace(rig, name="paper-rig")
    scen = {name: obj.scenario(name) for name in dict.fromkeys(c.scenario for c in cells)}
    plaus = plausibility(rig, obj.controllers, scen, workers)
    sens = sensitivity(setup, state.chosen, values, cells, sims, workers)
    whatifs = prediction_whatifs(setup, state.chosen, values, cells, workers)
    screen = []
    fit = [c for c in cells if c.role == "fit"]
    for units, stage in state.stages.items():
        best = stage.best or {}
        screen.append(
            {
                "gain_units": units,
                "generations": stage.generation,
                "best_objective": stage.best_f,
                "best_fit": best.get("fit"),
                "best_penalty": best.get("penalty"),
                "chosen": units == state.chosen,
                "stopped": stage.stopped,
                "values": best.get("values", {}),
                "worst_fit_cell_pct": _worst(best.get("sims", {}), fit),
            }
        )
    fit_pairs = {(c.scenario, c.controller) for c in fit}
    penalty = setup.plausibility_weight * sum(
        plausibility_penalty(r["pressure_max_pa"], r["pressure_min_pa"], r["sat_frac"], rig.plant)
        for r in plaus
        if (r["scenario"], r["controller"]) in fit_pairs
    )
    return Outcome(
        values=values,
        searched=searched,
        gain_units=state.chosen,
        rig=rig,
        cells=cell_rows(cells, sims),
        objective=score(sims, fit),
        penalty=penalty,
        plausibility=plaus,
        sensitivity=sens,
        screen=screen,
        whatifs=whatifs,
    )


def _worst(sims: Mapping[str, float], cells: Sequence[Cell]) -> float | None:
    errs = []
    for c in cells:
        v = sims.get("/".join(c.key))
        if v is None or not math.isfinite(v):
            return None
        errs.append(abs(100.0 * (v / c.paper - 1.0)))
    return max(errs) if errs else None


# ----------------------------------------------------------------------------------------
# Writers
# ----------------------------------------------------------------------------------------


def calibration_document(
    setup: CalibrationSetup, state: SearchState, outcome: Outcome, command: str
) -> dict:
    """The calibration.json document."""
    params = []
    for p in setup.space.params:
        v = outcome.values[p.key]
        z = p.to_unit(v)
        entry = {**p.to_dict(), "value": v, "at_bound": bool(z < 0.01 or z > 0.99)}
        if p.key in outcome.searched:
            entry["unidentified"] = True
            entry["searched_value"] = outcome.searched[p.key]
        params.append(entry)
    return {
        "version": __version__,
        "command": command,
        "seed": setup.seed,
        "budget": dataclasses.asdict(setup.budget),
        "base_rig": setup.base_rig,
        "gain_units": outcome.gain_units,
        "objective": outcome.objective,
        "objective_definition": "sum over fitted cells of ln(sim/paper)^2",
        "plausibility_weight": setup.plausibility_weight,
        "penalty": outcome.penalty,
        "searched_objective": outcome.objective + outcome.penalty,
        "evaluations": state.evaluations,
        "wall_time_s": state.wall_time,
        "parameters": params,
        "fixed": [
            {"key": k, "value": v, "reason": FIXED[k][1] if k in FIXED else ""}
            for k, v in setup.fixed.items()
        ],
        "cells": outcome.cells,
        "screen": outcome.screen,
        "plausibility": outcome.plausibility,
        "sensitivity": outcome.sensitivity,
        "prediction_whatifs": outcome.whatifs,
        "history": {u: s.history for u, s in state.stages.items()},
    }


def _fmt(v: float | None, spec: str = ".3f") -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else format(v, spec)


def _cell_table(rows: Sequence[dict]) -> list[str]:
    out = [
        "| table | scenario | controller | index | paper [deg] | sim [deg] | error |",
        "|---|---|---|---|---:|---:|---:|",
    ]
    for r in rows:
        err = "—" if r["error_pct"] is None else f"{r['error_pct']:+.0f} %"
        out.append(
            f"| {r['table']} | {r['scenario']} | {r['controller']} | {r['index']} | "
            f"{r['paper']:.4f} | {_fmt(r['sim'], '.4f')} | {err} |"
        )
    return out


def _summary(rows: Sequence[dict]) -> str:
    errs = [abs(r["error_pct"]) for r in rows if r["error_pct"] is not None]
    missing = len(rows) - len(errs)
    if not errs:
        return "no finished runs"
    within = {t: sum(e <= t for e in errs) for t in (10, 25, 35, 100)}
    text = (
        f"worst {max(errs):.0f} %, median {float(np.median(errs)):.0f} %; "
        f"{within[10]}/{len(rows)} within ±10 %, {within[25]}/{len(rows)} within ±25 %, "
        f"{within[35]}/{len(rows)} within ±35 %, {within[100]}/{len(rows)} within a factor 2"
    )
    return text + (f"; {missing} diverged" if missing else "")


def markdown_report(doc: dict) -> str:
    """The Markdown report from a calibration.json document."""
    cells = doc["cells"]
    by_role = {role: [c for c in cells if c["role"] == role] for role in ROLE_ORDER}
    lines = [
        "# Calibration of the paper-rig twin",
        "",
        f"`{doc['command']}` — ehakit {doc['version']}, seed {doc['seed']}, budget "
        f"`{doc['budget']['name']}` ({doc['evaluations']} candidates simulated, "
        f"{doc['wall_time_s'] / 60:.1f} min wall).",
        "",
        f"Objective J = {doc['objective_definition']}: **J = {doc['objective']:.4f}** over "
        f"{len(by_role['fit'])} fitted cells. Baseline gains read as **{doc['gain_units']}**.",
        "",
        "The search minimised J + w P, with P the plausibility penalty (chamber pressure above "
        "90 % of the relief setting or within 10 kPa of vapour pressure, command at the pump "
        "limit for more than half of the window; summed over the six fitted runs) and "
        f"w = {doc['plausibility_weight']:g}: w P = {doc['penalty']:.4f} here.",
        "",
        "Fitted cells (Tables 2 and 4, baselines) are the only paper numbers the search saw. "
        "Hold-out (Table 3, baselines) and prediction (ESMOBC, all tables) were simulated "
        "once, after the search, on the fitted twin; their paper values are printed beside.",
        "",
        "## Gain readings tried",
        "",
        "| gain_units | generations | best J + w P | its J | its w P | worst fitted cell "
        "| chosen |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for s in doc["screen"]:
        worst = "—" if s["worst_fit_cell_pct"] is None else f"{s['worst_fit_cell_pct']:.0f} %"
        lines.append(
            f"| {s['gain_units']} | {s['generations']} | {s['best_objective']:.3f} | "
            f"{_fmt(s.get('best_fit'))} | {_fmt(s.get('best_penalty'))} | {worst} | "
            f"{'yes' if s['chosen'] else ''} |"
        )
    lines += [
        "",
        "## Fitted parameters",
        "",
        "| parameter | value | unit | lower | upper | start | scale | why these bounds |",
        "|---|---:|---|---:|---:|---:|---|---|",
    ]
    for p in doc["parameters"]:
        flag = " (at bound)" if p["at_bound"] else ""
        if p.get("unidentified"):
            flag = f" (unidentified: search ended at {p['searched_value']:.4g}; start kept)"
        lines.append(
            f"| `{p['key']}` | {p['value']:.4g}{flag} | {p['unit']} | {p['lo']:.3g} | "
            f"{p['hi']:.3g} | {p['start']:.3g} | {'log' if p['log'] else 'linear'} | "
            f"{p['reason']} |"
        )
    lines += [
        "",
        "A parameter marked unidentified changes no fitted index at all between its searched "
        "and its start value (bit for bit): the twin keeps the documented start value.",
        "",
        "Fixed (not fitted):",
        "",
    ]
    for f in doc["fixed"]:
        lines.append(f"- `{f['key']}` = {f['value']:.4g}: {f['reason']}")
    for role, title in (
        ("fit", "Fit (Tables 2 and 4, baselines)"),
        ("holdout", "Hold-out (Table 3, baselines; never fitted)"),
        ("prediction", "Prediction (ESMOBC, paper gains, Table 1 model; never fitted)"),
    ):
        lines += ["", f"## {title}", "", _summary(by_role[role]), "", *_cell_table(by_role[role])]
    lines += _whatif_md(doc["prediction_whatifs"], doc["objective"])
    lines += _plausibility_md(doc["plausibility"])
    lines += _sensitivity_md(doc["sensitivity"])
    lines += ["", "![sim/paper per cell](cells.png)", ""]
    return "\n".join(lines) + "\n"


ROLE_ORDER = ("fit", "holdout", "prediction")


def _whatif_md(rows: Sequence[dict], j_fit: float) -> list[str]:
    if not rows:
        return []
    cols = list(rows[0]["cells"])
    lines = [
        "",
        "### What the prediction depends on (investigation, not fitted)",
        "",
        "ESMOBC on variants of the twin. A plant variant also moves the baselines: their J "
        f"on that variant is shown (fitted twin: J = {j_fit:.3f}).",
        "",
        "| variant | " + " | ".join(_short(c) for c in cols) + " | ESMOBC at pump limit | "
        "baselines' J |",
        "|---|" + "---:|" * (len(cols) + 2),
    ]
    for r in rows:
        sat = ", ".join(
            "—" if v is None or not math.isfinite(v) else f"{100 * v:.0f} %"
            for v in r["esmobc_sat_frac"].values()
        )
        j = "—" if r["baseline_objective"] is None else f"{r['baseline_objective']:.3f}"
        lines.append(
            f"| {r['variant']} | "
            + " | ".join(_fmt(r["cells"][c], ".3f") for c in cols)
            + f" | {sat} | {j} |"
        )
    return lines


def _plausibility_md(rows: Sequence[dict]) -> list[str]:
    lines = [
        "",
        "## Plausibility (whole runs)",
        "",
        "| scenario | controller | peak pump speed [rpm] | peak pressure [MPa abs] | "
        "relief cracks at [MPa abs] | min pressure [kPa abs] | vapour [kPa abs] | "
        "cavitation | at pump limit | load-pressure peaks per period | their swing [MPa] |",
        "|---|---|---:|---:|---:|---:|---:|---|---:|---:|---:|",
    ]
    for r in rows:
        if r["diverged"]:
            lines.append(f"| {r['scenario']} | {r['controller']} | diverged: {r['reason']} |")
            continue
        lines.append(
            f"| {r['scenario']} | {r['controller']} | {r['pump_speed_max_rpm']:.0f} | "
            f"{r['pressure_max_pa'] / 1e6:.2f} | {r['relief_crack_pa'] / 1e6:.2f} | "
            f"{r['pressure_min_pa'] / 1e3:.0f} | {r['vapour_pa'] / 1e3:.0f} | "
            f"{'yes' if r['cavitation'] else 'no'} | {100 * (r['sat_frac'] or 0):.1f} % | "
            f"{r.get('load_pressure_peaks_per_period', math.nan):.0f} | "
            f"{r.get('load_pressure_swing_pa', math.nan) / 1e6:.2f} |"
        )
    lines += [
        "",
        f"Load-pressure peaks count if they stand out by {LIMIT_CYCLE_PROMINENCE_PA / 1e6:g} MPa "
        "(evaluation window). Smooth tracking gives about one per reference period; more than "
        f"{LIMIT_CYCLE_PEAKS:g} is a limit cycle.",
    ]
    return lines


def _sensitivity_md(rows: Sequence[dict]) -> list[str]:
    if not rows:
        return []
    cols = list(rows[0]["change_pct"])
    short = {c: _short(c) for c in cols}
    lines = [
        "",
        "## Sensitivity",
        "",
        "Change of each index [%] for a +10 % step of one parameter (a parameter at zero steps "
        "by 10 % of its bound span). Rows are cells; columns are parameters.",
        "",
        "| cell | " + " | ".join(f"`{r['key'].partition('.')[2]}`" for r in rows) + " |",
        "|---|" + "---:|" * len(rows),
    ]
    for c in cols:
        vals = [r["change_pct"][c] for r in rows]
        lines.append(f"| {short[c]} | " + " | ".join(_fmt(v, "+.1f") for v in vals) + " |")
    lines.append("| ΔJ (fit) | " + " | ".join(f"{r['delta_objective']:+.3f}" for r in rows) + " |")
    lines.append("| step | " + " | ".join(r["step"] for r in rows) + " |")
    lines.append("| kind | " + " | ".join(r["kind"] for r in rows) + " |")
    return lines


def _short(key: str) -> str:
    scen, ctrl, index = key.split("/")
    return f"{scen} {ctrl} {index}"


def write_figure(doc: dict, path: Path) -> None:
    """Bar chart of sim/paper per cell (log scale), coloured by role."""
    from matplotlib.figure import Figure

    cells = doc["cells"]
    fig = Figure(figsize=(11, 4))
    ax = fig.add_subplot()
    colours = {"fit": "tab:blue", "holdout": "tab:orange", "prediction": "tab:red"}
    for i, c in enumerate(cells):
        ratio = (c["sim"] / c["paper"]) if c["sim"] else np.nan
        ax.bar(i, ratio, color=colours[c["role"]], bottom=0)
    ax.set_yscale("log")
    ax.axhline(1.0, color="k", lw=0.8)
    for band, style in ((1.25, ":"), (1.35, "--"), (2.0, "-.")):
        ax.axhline(band, color="grey", lw=0.6, ls=style)
        ax.axhline(1 / band, color="grey", lw=0.6, ls=style)
    ax.set_xticks(range(len(cells)))
    ax.set_xticklabels(
        [f"T{c['table']} {c['controller']} {c['index']}" for c in cells], rotation=90, fontsize=7
    )
    ax.set_ylabel("sim / paper")
    handles = [
        ax.bar(0, 0, color=col, label=role) for role, col in colours.items()
    ]  # legend proxies
    ax.legend(handles=handles, loc="upper right", fontsize=8)
    ax.set_title(f"paper-rig twin: J = {doc['objective']:.3f} ({doc['gain_units']})")
    fig.tight_layout()
    from ehakit.outdir import atomic_path

    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)


def preset_toml(doc: dict, rig: Rig) -> str:
    """The ``paper-rig`` preset: plant values that differ from the defaults, with provenance."""
    fitted = {p["key"]: p for p in doc["parameters"]}
    fixed = {f["key"]: f for f in doc["fixed"]}
    defaults = PlantParams()
    summary = {role: _counts(doc["cells"], role) for role in ROLE_ORDER}
    lines = [
        'name = "paper-rig"',
        'base = "table1"  # values not listed: the built-in defaults (Table 1)',
        'description = """Virtual twin of the paper\'s rig: truth-plant values fitted by '
        "`ehakit calibrate` to the model-free baselines (PID, PIDVFF, STW, gains read as "
        f"{doc['gain_units']}) of Tables 2 and 4: J = {doc['objective']:.3f}, "
        f"{summary['fit']}. Hold-out Table 3: {summary['holdout']}. ESMOBC (prediction): "
        f"{summary['prediction']}. See docs/calibration.md."
        '"""',
        "",
        "[plant]",
    ]
    for f in dataclasses.fields(PlantParams):
        key = f"plant.{f.name}"
        value = getattr(rig.plant, f.name)
        if f.name == "mass":
            continue
        if key in fitted:
            p = fitted[key]
            note = f"fitted in [{p['lo']:.3g}, {p['hi']:.3g}] {p['unit']}"
            if p.get("unidentified"):
                note = (
                    f"start value: the fit cannot see it (search ended at "
                    f"{p['searched_value']:.4g}, same fitted indexes)"
                )
        elif key in fixed:
            note = f"fixed: {fixed[key]['reason']}"
        elif value != getattr(defaults, f.name):
            note = f"from {doc['base_rig']}"
        else:
            continue
        lines.append(f"{f.name} = {_toml_float(value)}  # {note}")
    lines += ["", "[sensor]"]
    for f in dataclasses.fields(rig.sensor):
        lines.append(f"{f.name} = {_toml_float(getattr(rig.sensor, f.name))}")
    lines += ["", "[timing]"]
    for f in dataclasses.fields(rig.timing):
        lines.append(f"{f.name} = {_toml_float(getattr(rig.timing, f.name))}")
    lines += [
        "",
        "[provenance]",
        f"command = {json.dumps(doc['command'])}",
        f"seed = {doc['seed']}",
        f"budget = {json.dumps(doc['budget']['name'])}",
        f"ehakit_version = {json.dumps(doc['version'])}",
        f"base_rig = {json.dumps(doc['base_rig'])}",
        f"gain_units = {json.dumps(doc['gain_units'])}  # reading of the baseline gains",
        f"objective = {_toml_float(doc['objective'])}  # {doc['objective_definition']}",
        f"evaluations = {doc['evaluations']}",
        f"wall_time_s = {doc['wall_time_s']:.1f}",
    ]
    for c in doc["cells"]:
        lines += [
            "",
            "[[provenance.cells]]",
            f"table = {c['table']}",
            f"scenario = {json.dumps(c['scenario'])}",
            f"controller = {json.dumps(c['controller'])}",
            f"index = {json.dumps(c['index'])}",
            f"role = {json.dumps(c['role'])}",
            f"paper = {_toml_float(c['paper'])}",
            f"sim = {_toml_float(c['sim']) if c['sim'] is not None else 'nan'}",
            f"error_pct = {_toml_float(round(c['error_pct'], 2)) if c['error_pct'] is not None else 'nan'}",  # noqa: E501
        ]
    return "\n".join(lines) + "\n"


def _counts(cells: Sequence[dict], role: str) -> str:
    """'k/n cells within <band>, worst e %' for one role (bands: the issue's targets)."""
    ratios = [1 + c["error_pct"] / 100 for c in cells if c["role"] == role and c["sim"]]
    if not ratios:
        return "no finished runs"
    n = sum(c["role"] == role for c in cells)
    worst = max(abs(r - 1) for r in ratios) * 100
    if role == "prediction":
        inside = sum(0.5 <= r <= 2.0 for r in ratios)
        return f"{inside}/{n} cells within a factor 2, worst {worst:.0f} %"
    band = 0.35 if role == "holdout" else 0.25
    inside = sum(abs(r - 1) <= band for r in ratios)
    return f"{inside}/{n} cells within ±{band:.0%}, worst {worst:.0f} %"


def _toml_float(v: float) -> str:
    """A TOML number: ints stay ints, floats keep every digit (repr round-trips)."""
    return str(v) if isinstance(v, int) else repr(float(v))


def write_outputs(
    out: Path, setup: CalibrationSetup, state: SearchState, outcome: Outcome, command: str
) -> dict:
    """Write calibration.json, report.md, cells.png and paper-rig.toml into ``out``."""
    doc = calibration_document(setup, state, outcome, command)
    jsonio.write_json(out / "calibration.json", _clean(doc))
    from ehakit.outdir import write_text

    write_text(out / "report.md", markdown_report(doc))
    write_figure(doc, out / "cells.png")
    write_text(out / "paper-rig.toml", preset_toml(doc, outcome.rig))
    return doc


def _clean(obj):
    """Replace non-finite floats with None so the JSON is standard."""
    if isinstance(obj, float):
        return None if math.isnan(obj) else obj  # ±inf: written as "inf" (jsonio)
    if isinstance(obj, dict):
        return {k: _clean(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean(v) for v in obj]
    return obj


__all__ = [
    "Outcome",
    "calibration_document",
    "evaluate_outcome",
    "log_ratio",
    "markdown_report",
    "preset_toml",
    "write_outputs",
]
