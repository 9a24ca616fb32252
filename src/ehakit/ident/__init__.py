"""System identification from rig logs: a twin of the user's own rig (``ehakit identify``).

* :mod:`~ehakit.ident.logs` reads and validates logs (CSV, parquet);
* :mod:`~ehakit.ident.excite` designs identification experiments (``ehakit excite``);
* :mod:`~ehakit.ident.replay` replays a logged command through the compiled plant;
* :mod:`~ehakit.ident.space` the identified parameters, their bounds and log scale;
* :mod:`~ehakit.ident.fit` the multiple-shooting output-error estimator;
* :mod:`~ehakit.ident.uncertainty` intervals, correlations and identifiability;
* :mod:`~ehakit.ident.report` identified.toml, identification.json, figures and report;
* :mod:`~ehakit.ident.cli` the ``identify`` and ``excite`` commands.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ehakit._lazy import lazy_exports

if TYPE_CHECKING:
    from ehakit.ident.excite import Design as Design
    from ehakit.ident.excite import design as design
    from ehakit.ident.logs import Log as Log
    from ehakit.ident.logs import LogError as LogError
    from ehakit.ident.logs import Units as Units
    from ehakit.ident.logs import read_log as read_log
    from ehakit.ident.pipeline import Identification as Identification
    from ehakit.ident.pipeline import ParamResult as ParamResult
    from ehakit.ident.pipeline import identify as identify
    from ehakit.ident.report import write_all as write_all

if not TYPE_CHECKING:  # type checkers see the imports above, not a fallback
    __getattr__, __dir__, __all__ = lazy_exports(__name__, __file__)
