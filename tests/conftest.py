"""Fixtures shared by the core test suite."""

from __future__ import annotations

import pytest

import ehakit as ek


@pytest.fixture(scope="session")
def default_rig() -> ek.Rig:
    """The rig these tests' numbers were measured on: ``air-friction-rig``, the default until
    issue 15 (now ``ehakit.params.presets.DEFAULT_RIG`` is ``table1-low-leak``)."""
    return ek.load_rig("air-friction-rig")


@pytest.fixture(scope="session")
def matched_rig() -> ek.Rig:
    """Table 1 as the truth with an ideal encoder: the controller's model is the plant's."""
    return ek.load_rig("table1").with_overrides({"sensor.counts_per_rev": 0})


@pytest.fixture(scope="session")
def chromium_path() -> str:
    """Debian's headless chromium (``make test`` installs it via scripts/ensure-chromium.sh)."""
    import shutil

    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("chromium not installed: run scripts/ensure-chromium.sh (make test does)")
    return path
