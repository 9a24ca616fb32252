"""Fixtures shared by the core test suite."""

from __future__ import annotations

import pytest

import ehakit as ek


@pytest.fixture(scope="session")
def default_rig() -> ek.Rig:
    return ek.load_rig("default-rig")


@pytest.fixture(scope="session")
def matched_rig() -> ek.Rig:
    """Table 1 as the truth with an ideal encoder: the controller's model is the plant's."""
    return ek.load_rig("table1").with_overrides({"sensor.counts_per_rev": 0})
