"""Robustness studies at scale: Monte Carlo over uncertain rigs, and parameter sweeps.

A study is a TOML spec (:mod:`ehakit.study.spec`) whose every run is a pure function of
the spec and the run's number. Runs go in chunks to the batch engine, locally or on a
Dask cluster (:mod:`ehakit.study.execute`); each chunk lands atomically as one Parquet
file (:mod:`ehakit.study.store`), so a study resumes where it stopped. Summaries, the
worst runs replayed, figures and sweep maps are derived from those files::

    from ehakit.study import load_study, execute_study, read_results
    study = load_study("examples/studies/fast-light-robustness.toml")
    execute_study(study, "out/fast-light")
    table = read_results("out/fast-light")

Names are imported lazily, so the command line can register the study commands without
loading numba or scipy.
"""

from __future__ import annotations

from ehakit._lazy import lazy_exports

_EXPORTS = {
    "Choice": "ehakit.study.distributions",
    "Distribution": "ehakit.study.distributions",
    "Fixed": "ehakit.study.distributions",
    "LogNormal": "ehakit.study.distributions",
    "Normal": "ehakit.study.distributions",
    "Uniform": "ehakit.study.distributions",
    "ExecutionReport": "ehakit.study.execute",
    "execute_study": "ehakit.study.execute",
    "StudyOutcome": "ehakit.study.pipeline",
    "finish_montecarlo": "ehakit.study.pipeline",
    "finish_sweep": "ehakit.study.pipeline",
    "run_study_file": "ehakit.study.pipeline",
    "run_chunk": "ehakit.study.runs",
    "Axis": "ehakit.study.spec",
    "Parameter": "ehakit.study.spec",
    "Study": "ehakit.study.spec",
    "load_study": "ehakit.study.spec",
    "parse_study": "ehakit.study.spec",
    "StudyFolder": "ehakit.study.store",
    "StudyFolderError": "ehakit.study.store",
    "read_results": "ehakit.study.store",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _EXPORTS)
