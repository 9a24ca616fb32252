"""The public API's docstring examples run as written (doctest)."""

from __future__ import annotations

import doctest

import pytest

import ehakit.params.search
import ehakit.sim.batch


@pytest.mark.parametrize("module", [ehakit.sim.batch, ehakit.params.search])
def test_docstring_examples_run(module):
    result = doctest.testmod(module, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 0 and result.failed == 0
