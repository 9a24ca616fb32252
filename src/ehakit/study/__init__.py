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

from typing import TYPE_CHECKING

from ehakit._lazy import lazy_exports

if TYPE_CHECKING:
    from ehakit.study.design import Axis as Axis
    from ehakit.study.design import Parameter as Parameter
    from ehakit.study.design import Study as Study
    from ehakit.study.distributions import Choice as Choice
    from ehakit.study.distributions import Distribution as Distribution
    from ehakit.study.distributions import Fixed as Fixed
    from ehakit.study.distributions import LogNormal as LogNormal
    from ehakit.study.distributions import Normal as Normal
    from ehakit.study.distributions import Uniform as Uniform
    from ehakit.study.execute import ExecutionReport as ExecutionReport
    from ehakit.study.execute import execute_study as execute_study
    from ehakit.study.pipeline import StudyOutcome as StudyOutcome
    from ehakit.study.pipeline import finish_montecarlo as finish_montecarlo
    from ehakit.study.pipeline import finish_sweep as finish_sweep
    from ehakit.study.pipeline import run_study_file as run_study_file
    from ehakit.study.runs import run_chunk as run_chunk
    from ehakit.study.spec import load_study as load_study
    from ehakit.study.spec import parse_study as parse_study
    from ehakit.study.store import StudyFolder as StudyFolder
    from ehakit.study.store import StudyFolderError as StudyFolderError
    from ehakit.study.store import read_results as read_results

if not TYPE_CHECKING:  # type checkers see the imports above, not a fallback
    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__)
