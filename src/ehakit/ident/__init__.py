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
