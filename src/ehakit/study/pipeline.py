"""A whole study from spec to outputs: run the chunks, then summarise, replay and plot.

Outputs of a Monte Carlo study (besides ``chunks/`` and ``manifest.json``):
``summary.json``, ``summary.csv``, ``worst/*.csv`` + ``worst/worst.json`` and
``figures/*.png``. Outputs of a sweep: ``sweep.csv`` and ``figures/map-*.png``. Derived
outputs are rebuilt from the chunks on every completion, so a resumed study ends with the
same files as an uninterrupted one.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehakit.study.design import MONTECARLO, SWEEP, Study
from ehakit.study.execute import ExecutionReport, Progress, execute_study
from ehakit.study.spec import load_study
from ehakit.study.store import StudyFolder


@dataclass
class StudyOutcome:
    """A finished study: its spec, what execution did, its summary and the files written."""

    study: Study
    report: ExecutionReport
    summary: dict | None = None
    files: list[Path] = field(default_factory=list)


def run_study_file(
    spec: str | Path,
    out: str | Path,
    *,
    kind: str,
    workers: int | None = None,
    scheduler: str | None = None,
    client: Any = None,
    resume: bool = False,
    force: bool = False,
    progress: Progress | None = None,
    figures: bool = True,
) -> StudyOutcome:
    """Load the spec at ``spec`` (a ``kind`` study), run it into ``out`` and finish it.

    See :func:`ehakit.study.execute.execute_study` for the execution arguments.
    """
    from ehakit.params.spec import read_text
    from ehakit.study.execute import check_scheduler, scheduler_address
    from ehakit.study.store import open_study_folder

    study = load_study(spec, kind=kind)
    if client is None:
        check_scheduler(scheduler_address(scheduler))
    with open_study_folder(out, kind, force=force, resume=resume) as folder:
        report = execute_study(
            study,
            out,
            workers=workers,
            scheduler=scheduler,
            client=client,
            resume=resume,
            force=force,
            spec_text=read_text(spec, "study spec"),
            progress=progress,
            folder=folder,
        )
        if kind == MONTECARLO:
            return finish_montecarlo(study, report, figures=figures)
        return finish_sweep(study, report, figures=figures)


def finish_montecarlo(study: Study, report: ExecutionReport, figures: bool = True) -> StudyOutcome:
    """Summary (JSON/CSV), the worst runs replayed, and the figures of a finished study."""
    from ehakit.study.summary import save_summary, summarize
    from ehakit.study.worst import replay, save_worst, select_worst

    folder: StudyFolder = report.folder
    summary = summarize(folder, study)
    files = save_summary(summary, folder.root)
    worst = replay(study, select_worst(folder, study, study.keep_worst))
    if worst:
        files += save_worst(worst, folder.root)
    if figures:
        from ehakit.study.figures import distribution_figures, sensitivity_figures, worst_figures

        fig_dir = folder.root / "figures"  # created (and recorded) by the first figure
        files += distribution_figures(folder, study, summary, fig_dir)
        files += sensitivity_figures(folder, study, summary, fig_dir)
        files += worst_figures(worst, fig_dir)
    return StudyOutcome(study=study, report=report, summary=summary, files=files)


def finish_sweep(study: Study, report: ExecutionReport, figures: bool = True) -> StudyOutcome:
    """``sweep.csv`` and the map figures of a finished sweep."""
    from ehakit.study.maps import map_figures, save_sweep_csv, sweep_frame

    folder: StudyFolder = report.folder
    frame = sweep_frame(folder, study)
    files = [save_sweep_csv(frame, folder.root)]
    if figures:
        fig_dir = folder.root / "figures"  # created (and recorded) by the first figure
        files += map_figures(frame, study, fig_dir)
    return StudyOutcome(study=study, report=report, files=files)


__all__ = ["MONTECARLO", "SWEEP", "StudyOutcome", "finish_montecarlo", "finish_sweep",
           "run_study_file"]  # fmt: skip
