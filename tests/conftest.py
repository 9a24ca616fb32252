"""Fixtures shared by the core test suite."""

from __future__ import annotations

import pytest

import ehakit as ek


@pytest.fixture(scope="session")
def default_rig() -> ek.Rig:
    """The rig these tests' numbers were measured on: ``air-friction-rig``, the default until
    issue 15 (the default is now ``ehakit.params.presets.DEFAULT_RIG``)."""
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


@pytest.fixture(autouse=True)
def _registries_as_found():
    """Each test leaves the controller and observer registries as it found them (a plug-in
    one test registers from a file must not clash with another's of the same name, whatever
    the order the tests run in). The installed plug-ins are loaded first, so the snapshot
    keeps them."""
    from ehakit.control.registry import CONTROLLERS, OBSERVERS, load_entry_points

    load_entry_points()
    controllers, observers = dict(CONTROLLERS), dict(OBSERVERS)
    yield
    CONTROLLERS.clear()
    CONTROLLERS.update(controllers)
    OBSERVERS.clear()
    OBSERVERS.update(observers)
