"""The paper's comparison over an ensemble of rigs: bands, ranking probabilities, warnings.

:mod:`~ehakit.comparison.members` runs every member through the batch engine,
:mod:`~ehakit.comparison.bands` holds the weighted statistics,
:mod:`~ehakit.comparison.document` turns both into the ``ensemble`` part of
``results.json`` (and its tables), :mod:`~ehakit.comparison.figures` draws the bands.
"""
