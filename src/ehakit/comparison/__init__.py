"""The paper's comparison (``ehakit reproduce``), on the default rig and over an ensemble.

:mod:`~ehakit.comparison.report` holds the default rig's runs, ``results.json``'s document,
the verdicts, Tables 2-4 and Figures 4-11; :mod:`~ehakit.comparison.report_html` puts
``report.html`` together (both say what the report holds; :mod:`ehakit.render` formats it).
:mod:`~ehakit.comparison.members` runs every member through the batch engine,
:mod:`~ehakit.comparison.bands` holds the weighted statistics,
:mod:`~ehakit.comparison.document` turns both into the ``ensemble`` part of
``results.json`` (and its tables), :mod:`~ehakit.comparison.figures` draws the bands.
"""
