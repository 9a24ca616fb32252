"""One tuning run end to end: search, gain file, held-out report, summary."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from ehakit.control import Controller
from ehakit.tuning.driver import TuneSettings, paths, prepare_out, run_search, tune_folder
from ehakit.tuning.gains import write_gains
from ehakit.tuning.report import (
    holdout_variations,
    report_document,
    run_holdout,
    stability_info,
    summarize_holdout,
    write_report,
    write_summary,
)
from ehakit.tuning.space import paper_controller


@dataclass(frozen=True)
class TuneOutcome:
    """What :func:`tune` produced: the tuned controller, the report data and the files."""

    controller: Controller
    report: dict
    files: dict[str, Path]


def tune(
    settings: TuneSettings,
    out: str | Path,
    resume: bool = False,
    force: bool = False,
    workers: int | None = None,
    progress: Callable[[dict], None] | None = None,
    loop_info: bool = True,
) -> TuneOutcome:
    """Tune ``settings.controller``, then judge it on the held-out set.

    Writes ``OUT/<controller>-tuned.toml`` (best candidate; the paper's gains if nothing
    better was found), ``<controller>-report.md`` / ``.json``, the checkpoint and the
    evaluation log, and rebuilds ``OUT/summary.md`` / ``.json`` from every report in OUT.
    Refuses to overwrite an earlier run unless ``force``; ``resume`` continues one.
    ``progress`` receives the driver's events and {"event": "holdout"} before the
    held-out runs. ``loop_info`` adds the linearised loop radii to the report.
    """
    out = Path(out)
    with tune_folder(out, settings.controller, resume, force):
        prepare_out(out, settings.controller, resume, force)
        t0 = time.perf_counter()
        state, problem, _ = run_search(settings, out, resume=resume, workers=workers,
                                       progress=progress)  # fmt: skip
        t_search = time.perf_counter() - t0
        s = problem.settings
        best = state.best
        tuned = problem.space.build(problem.paper, best["z"]) if best else problem.paper
        files = paths(out, s.controller)
        meta = {
            "tool": "ehakit tune",
            "controller": s.controller,
            "rig": problem.rig.name,
            "seed": s.seed,
            "evaluations": state.evaluations,
            "objective_J": best["J"] if best else None,
            "start_J": (state.start or {}).get("J"),
            "report": files["report_md"].name,
        }
        write_gains(files["gains"], tuned, meta, force=True)  # this run's own output
        if progress:
            progress({"event": "holdout"})
        t1 = time.perf_counter()
        variations = holdout_variations(s.seed, s.holdout, s.spread)
        ctrls = {"tuned": tuned, "paper": problem.paper}
        if s.controller != "esmobc":
            ctrls["yardstick"] = paper_controller("esmobc")
        rows = run_holdout(ctrls, problem.rig, problem.scenarios, variations, workers)
        yard = "yardstick" if "yardstick" in ctrls else "paper"
        holdout = summarize_holdout(rows, [x.name for x in problem.scenarios], s.weights, yard)
        stab = stability_info(tuned, problem.paper, problem.rig, problem.scenarios, s.rules,
                              loop_info)  # fmt: skip
        t_hold = time.perf_counter() - t1
        doc = report_document(
            state=state, problem=problem, tuned=tuned, holdout=holdout, holdout_rows=rows,
            variations=variations, stability=stab,
            seconds={"search": t_search, "holdout": t_hold, "search_total": state.elapsed},
        )  # fmt: skip
        write_report(doc, files["report_md"], files["report_json"])
        summary = write_summary(out)
        if summary is not None:
            files = {**files, "summary": summary}
    return TuneOutcome(tuned, doc, files)


__all__ = ["TuneOutcome", "tune"]
